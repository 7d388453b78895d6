"""One guard for GUI callbacks: an exception becomes a red notification instead of a log line.

viser only prints the exceptions its callbacks raise, so a failed click would look like nothing
happened. ``callback_guard(notify, what)`` wraps a callback ``fn(event)``: a
:class:`~tsvec_core.TsvecInputError` is shown verbatim, anything else with its type (and the
traceback goes to the log), to the client that clicked. Nothing here knows the studio or the
robot: ``notify`` is any ``notify(title, body, *, error, client)`` (e.g. ``StudioHost.notify``).
"""

from __future__ import annotations

import functools
import logging
import traceback
from collections.abc import Callable
from typing import Any

from tsvec_core import TsvecInputError

from .worker import describe_exception

log = logging.getLogger("tsvec.gui")

Notify = Callable[..., None]


def callback_guard(notify: Notify, what: str) -> Callable[[Callable], Callable]:
    """Decorator for a GUI callback ``fn(event, ...)``: exceptions become ``notify(what, ...)``.

    Args:
        notify: ``notify(title, body, *, error: bool, client)``.
        what: the notification title (the action: "Solve IK", "Placement").
    """

    def deco(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapped(event: Any = None, *a: Any, **kw: Any) -> Any:
            client = getattr(event, "client", None)
            try:
                return fn(event, *a, **kw)
            except TsvecInputError as e:
                notify(what, str(e), error=True, client=client)
            except Exception as e:
                log.error("%s failed:\n%s", what, traceback.format_exc())
                notify(what, describe_exception(e), error=True, client=client)
            return None

        return wrapped

    return deco
