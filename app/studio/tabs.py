"""Which tab of the studio's panel each browser shows (viser keeps that in the browser only).

viser 1.1 sends nothing when a tab is selected, but the studio must know: the brush cursor and
click-painting belong to the Paint tab only. So every browser gets, on connect,

* a client-only button group labelled :data:`LABEL` with one button per tab label (hidden by
  the script below; clicking a button is an ordinary GUI event that names the client), and
* a small script (viser's ``RunJavascriptMessage``, the mechanism viser itself uses to load
  plotly.js) that watches the tab strip's ``aria-selected`` attributes and clicks the button of
  the selected tab whenever the selection changes.

A browser whose script never reported (or an old client) counts as "unknown", and callers treat
unknown like every tab (the studio's behaviour before this existed).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from .viser_hooks import run_javascript

log = logging.getLogger("tsvec.studio")

LABEL = "tsvec-active-tab"
"""Label of the hidden button group (the script finds the group by it)."""

_SCRIPT = """(() => {
  const LABEL = %(label)s, TABS = %(tabs)s, KEY = "__tsvecTabWatch";
  if (window[KEY]) window[KEY].disconnect();
  let last = null, queued = false;
  const group = () => {
    for (const l of document.querySelectorAll("label")) {
      if (l.textContent !== LABEL) continue;
      let el = l;  // up to the row that holds the label and the buttons
      while (el && el.querySelectorAll("button").length < TABS.length) el = el.parentElement;
      return el;
    }
    return null;
  };
  const report = () => {
    queued = false;
    const g = group();
    if (!g) return;
    const box = g.parentElement || g;
    if (box.style.display !== "none") box.style.display = "none";
    let sel = null;
    for (const t of document.querySelectorAll('[role="tab"][aria-selected="true"]')) {
      const name = (t.getAttribute("title") || t.textContent || "").trim();
      if (TABS.includes(name)) { sel = name; break; }
    }
    if (sel === null || sel === last) return;
    for (const b of g.querySelectorAll("button")) {
      if (b.textContent.trim() === sel) { last = sel; b.click(); return; }
    }
  };
  const obs = new MutationObserver(() => {
    if (!queued) { queued = true; requestAnimationFrame(report); }
  });
  obs.observe(document.body, {subtree: true, childList: true, attributes: true,
                              attributeFilter: ["aria-selected"]});
  window[KEY] = obs;
  report();
})();"""


class ActiveTabs:
    """The selected tab of every connected browser.

    Args:
        server: the ``viser.ViserServer``.
        labels: the tab labels of the panel's tab group, in order.
        on_change: ``on_change(client, label)`` after a browser selected another tab (called on
            viser's callback threads; exceptions are logged).
    """

    def __init__(
        self, server: Any, labels: Sequence[str], on_change: Callable[[Any, str], None]
    ) -> None:
        self._server = server
        self.labels = tuple(str(x) for x in labels)
        self._on_change = on_change
        self._lock = threading.Lock()
        self._active: dict[int, str] = {}
        self._script = _SCRIPT % {"label": json.dumps(LABEL), "tabs": json.dumps(self.labels)}

    def attach(self, client: Any) -> None:
        """Give a newly connected browser its hidden reporter and the script."""
        group = client.gui.add_button_group(LABEL, self.labels, order=1e9)

        def clicked(event) -> None:
            label = str(group.value)
            if label not in self.labels:
                return
            with self._lock:
                changed = self._active.get(client.client_id) != label
                self._active[client.client_id] = label
            if changed:
                try:
                    self._on_change(client, label)
                except Exception:
                    log.exception("tab change of client %s", client.client_id)

        group.on_click(clicked)
        run_javascript(self._server, client.client_id, self._script)

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._active.pop(client_id, None)

    def get(self, client_id: int | None) -> str | None:
        """The tab a browser shows, or None when it has not said (yet)."""
        with self._lock:
            return self._active.get(client_id) if client_id is not None else None

    def shows(self, client_id: int | None, label: str) -> bool:
        """Whether a browser shows ``label`` — or has not said which tab it shows."""
        tab = self.get(client_id)
        return tab is None or tab == label
