"""Server-side checks of every value a browser sends for a GUI widget.

A browser (or anything speaking viser's protocol) can send any msgpack value for any widget:
``1e300`` for an integer field, ``NaN``, a string, a list, a dropdown option that does not exist.
:func:`check_value` decides before viser stores or echoes it (app/studio/viser_hooks.py) and
returns the value to store (integers as ``int``) or raises :class:`FieldError` with a short
reason; the studio then restores the old value in that browser and tells it in one line.

Every widget gets the check of its type (number or slider: a finite number in its min/max;
dropdown and button group: one of its options; checkbox: a bool; button: a press; text: a
bounded string; upload buttons take files only through viser's file transfer). Fields with a
meaning in the core add the core's own check (:func:`plan_field_rule`, :func:`weight_rule`,
:func:`scene_field_rule`), so the bounds live in one place: ``PlanConfig.validated``,
``Weights.validate``, ``SceneConfig`` / ``SdfConfig`` and the studio's memory caps in
``jobs.PLAN_PARAM_LIMITS``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import traceback
from collections.abc import Callable
from typing import Any

import viser

from app import defaults
from tsvec_core import TsvecInputError

from .viser_hooks import gui_input_handle, gui_update_message, send_to_client
from .worker import describe_exception

log = logging.getLogger("tsvec.studio")

MAX_TEXT = 10_000


class FieldError(ValueError):
    """A refused GUI value (the message says why, without the value's label)."""


@dataclasses.dataclass(frozen=True)
class Rule:
    """Extra constraints of one widget.

    Attributes:
        integer: the value must be a whole number (stored as int).
        lo, hi: inclusive bounds (None: the widget's own min/max).
        check: the core's check of a candidate value; raises TsvecInputError to refuse.
    """

    integer: bool = False
    lo: float | None = None
    hi: float | None = None
    check: Callable[[Any], None] | None = None


def show(v: Any) -> str:
    """A value as the user should read it in a message (short, one line)."""
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**15:
        return f"{float(v):g}" if abs(v) < 10**308 else "a huge number"
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "…"


def _number(v: Any, *, integer: bool, lo: float | None, hi: float | None) -> int | float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FieldError(f"{show(v)} is not a number")
    if isinstance(v, float) and not math.isfinite(v):
        raise FieldError(f"{show(v)} is not a finite number")
    span = f"[{show(lo) if lo is not None else '-inf'}, {show(hi) if hi is not None else 'inf'}]"
    if integer and isinstance(v, float) and not v.is_integer():
        raise FieldError(f"{show(v)} is not a whole number")
    # Compare before converting: int(1e300) is exact but cannot be sent back to a browser.
    if (lo is not None and v < lo) or (hi is not None and v > hi) or abs(v) > 2**53:
        raise FieldError(f"{show(v)} is outside {span}")
    return int(v) if integer else float(v)


def check_value(handle: Any, value: Any, rule: Rule | None = None) -> Any:
    """The value to store for ``handle`` (viser GUI handle), or FieldError."""
    if isinstance(handle, viser.GuiUploadButtonHandle):
        raise FieldError("files arrive through the upload, not as a value")
    if isinstance(handle, viser.GuiButtonHandle):
        if value is not True:
            raise FieldError(f"{show(value)} is not a button press")
        return True
    if isinstance(handle, viser.GuiCheckboxHandle):
        if not isinstance(value, bool):
            raise FieldError(f"{show(value)} is not true/false")
        return value
    if isinstance(handle, viser.GuiDropdownHandle | viser.GuiButtonGroupHandle):
        options = tuple(handle.options)
        if not isinstance(value, str) or value not in options:
            raise FieldError(f"{show(value)} is not one of {', '.join(options)[:200]}")
        return value
    if isinstance(handle, viser.GuiTextHandle):
        if not isinstance(value, str) or len(value) > MAX_TEXT or "\x00" in value:
            raise FieldError(f"{show(value)} is not a text of at most {MAX_TEXT} characters")
        return value
    if isinstance(handle, viser.GuiNumberHandle | viser.GuiSliderHandle):
        rule = rule or Rule()
        integer = rule.integer or (
            isinstance(handle.value, int) and float(getattr(handle, "step", 1) or 1).is_integer()
        )
        lo = rule.lo if rule.lo is not None else getattr(handle, "min", None)
        hi = rule.hi if rule.hi is not None else getattr(handle, "max", None)
        v = _number(value, integer=integer, lo=lo, hi=hi)
        if rule.check is not None:
            try:
                rule.check(v)
            except TsvecInputError as e:
                raise FieldError(str(e)) from None
        return v
    if isinstance(handle, viser.GuiMultiSliderHandle | viser.GuiVector2Handle |
                  viser.GuiVector3Handle | viser.GuiRgbHandle | viser.GuiRgbaHandle):  # fmt: skip
        cur = tuple(handle.value)
        if not isinstance(value, list | tuple) or len(value) != len(cur):
            raise FieldError(f"{show(value)} is not {len(cur)} numbers")
        is_int = [isinstance(c, int) and not isinstance(c, bool) for c in cur]
        lo = getattr(handle, "min", None)
        hi = getattr(handle, "max", None)
        if isinstance(handle, viser.GuiRgbHandle | viser.GuiRgbaHandle):
            lo, hi = 0, 255
        return tuple(_number(x, integer=i, lo=lo if isinstance(lo, int | float) else None,
                             hi=hi if isinstance(hi, int | float) else None)
                     for x, i in zip(value, is_int, strict=True))  # fmt: skip
    raise FieldError("this widget does not take values from the browser")


# ---- rules with the core's checks -------------------------------------------------------------
def plan_field_rule(name: str, method: Callable[[], str]) -> Rule:
    """A Plan-tab field checked by the core's ``PlanConfig.validated`` (for the method chosen
    now) and the studio's caps (``jobs.PLAN_PARAM_LIMITS``)."""
    from tsvec_core import METHODS, PlanConfig

    from .jobs import PLAN_PARAM_LIMITS

    lo, hi = PLAN_PARAM_LIMITS.get(name, (None, None))
    integer = name in ("n_particles", "iters", "steps", "seed")

    def check(v: Any) -> None:
        if name in PlanConfig.__dataclass_fields__:
            m = method()
            PlanConfig.fast(m if m in METHODS else defaults.METHOD, **{name: v})

    return Rule(integer=integer, lo=lo, hi=hi, check=check)


def weight_rule(name: str) -> Rule:
    """An energy weight checked by the core's ``Weights.validate``."""
    from tsvec_core import Weights

    return Rule(check=lambda v: Weights(**{name: v}).validate())


def scene_field_rule(name: str) -> Rule:
    """A Preparation field checked by ``SceneConfig`` (points, eigenfunctions) or
    ``SdfConfig`` (steps), plus the widget's bounds."""
    from tsvec_core import SceneConfig, SdfConfig

    def check(v: Any) -> None:
        if name == "sdf_steps":
            SdfConfig(steps=int(v))
        else:
            SceneConfig(**{name: int(v)})

    return Rule(integer=True, check=check)


# ---- the gate in front of viser ----------------------------------------------------------------
class ValueGate:
    """Checks every GUI value a browser sends, before viser stores or echoes it (installed by
    :func:`app.studio.viser_hooks.install_gui_gate`; runs on viser's event loop).

    Args:
        server: the viser server.
        rules: ``id(handle) -> Rule`` for the fields with a meaning in the core.
        refused: ``refused(client_id, text)`` tells the sender why (one line).
    """

    def __init__(
        self, server: Any, rules: dict[int, Rule], refused: Callable[[int, str], None]
    ) -> None:
        self._server = server
        self._rules = rules
        self._refused = refused

    def __call__(self, client_id: int, message: Any) -> bool:
        """True: let viser handle the update. Refused values are not stored: the sender's widget
        gets the current value back and a notification; every other browser never sees them."""
        updates = message.updates
        handle = gui_input_handle(self._server, message.uuid)
        if handle is None:
            return True  # viser ignores unknown widgets
        label = str(getattr(handle, "label", "") or "value")
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            # The web client only ever sends {"value": …}; anything else is not a browser.
            log.warning("refused GUI update of %r with fields %s", label,
                        sorted(map(str, updates))[:5] if isinstance(updates, dict) else "?",
                        extra={"event": "gui_refused", "client": client_id})  # fmt: skip
            return False
        try:
            updates["value"] = check_value(handle, updates["value"], self._rules.get(id(handle)))
            return True
        except FieldError as e:
            reason = str(e)
        except Exception as e:  # a check must never break the event loop
            log.error("checking %r failed:\n%s", label, traceback.format_exc())
            reason = describe_exception(e)
        old = handle.value
        # Buttons (and button groups, upload buttons) hold no value the browser shows.
        buttonlike = (
            viser.GuiButtonHandle,
            viser.GuiButtonGroupHandle,
            viser.GuiUploadButtonHandle,
        )
        if not isinstance(handle, buttonlike):
            try:
                send_to_client(
                    self._server, client_id, gui_update_message(message.uuid, {"value": old})
                )
            except Exception:
                log.exception("restoring %r in client %s", label, client_id)
        kept = "" if isinstance(handle, buttonlike) else f"; kept {show(old)}"
        self._refused(client_id, f"{label}: {reason}{kept}")
        return False
