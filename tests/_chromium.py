"""Debian's chromium under playwright, the one way the tests and benchmarks start it.

Never ``playwright install``: the system browser at ``$TSVEC_CHROMIUM`` (default
/usr/bin/chromium). Current playwright refuses ``--user-data-dir`` in ``args``, so the profile
folder is passed to ``launch_persistent_context`` instead.
"""

from __future__ import annotations

import os
from typing import Any

CHROMIUM = os.environ.get("TSVEC_CHROMIUM", "/usr/bin/chromium")
ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def launch(playwright: Any, profile_dir: str, **kwargs: Any) -> Any:
    """A headless persistent chromium context (``kwargs`` go to playwright, e.g. viewport)."""
    return playwright.chromium.launch_persistent_context(
        str(profile_dir), executable_path=CHROMIUM, headless=True, args=list(ARGS), **kwargs
    )
