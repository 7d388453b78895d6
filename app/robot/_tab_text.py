"""The Robot tab's texts: markdown tables of an IK result and of a reachability report, and the
one-line verdicts of a placement search (pure functions of the results)."""

from __future__ import annotations

import numpy as np

from ._ik import IkResult
from ._reach import NEAR_LIMIT_RAD, PlacementSuggestion, ReachReport, placement_measure


def index_ranges(idx: np.ndarray, limit: int = 12) -> str:
    """``[0,1,2,5,7,8]`` → ``"0–2, 5, 7–8"`` (at most ``limit`` ranges, then "…")."""
    idx = np.unique(np.asarray(idx, int))
    if len(idx) == 0:
        return "none"
    out, start, prev = [], idx[0], idx[0]
    for k in list(idx[1:]) + [None]:
        if k is not None and k == prev + 1:
            prev = k
            continue
        out.append(f"{start}" if start == prev else f"{start}–{prev}")
        if k is not None:
            start = prev = k
    more = " …" if len(out) > limit else ""
    return ", ".join(out[:limit]) + more


def errors_table(res: IkResult) -> str:
    """The error figures of an IK result as a markdown table."""
    pe, oe = res.position_error_mm, res.orientation_error_deg
    ncol = len(res.collision_waypoints)
    col = "none"
    if ncol:
        k, g, w, d = res.collisions[0]
        col = f"**{ncol} waypoints** (first: {k}, {g} in {w}, {1000 * d:.1f} mm)"
    bad = len(res.failing_waypoints)
    verdict = "yes" if res.reachable else f"**NO** ({bad} waypoints not ok)"
    rows = [
        ("reachable", verdict),
        ("waypoints · duration", f"{len(res.t)} · {res.t[-1]:.2f} s"),
        ("position error max / mean", f"{pe.max():.3f} / {pe.mean():.3f} mm"),
        ("orientation error max / mean", f"{oe.max():.3f} / {oe.mean():.3f} °"),
        ("joint-limit margin (worst)", f"{np.rad2deg(res.joint_limit_margin):.2f} °"),
        ("max joint speed / limit", f"{res.max_velocity_ratio:.2f}"),
        ("collisions", col),
        ("IK time", f"{res.solve_time_s:.2f} s"),
    ]
    return "| figure | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def reach_markdown(rep: ReachReport, total: int) -> str:
    """A reachability report as markdown (names the unreachable waypoints)."""
    nf, nn, nc = (
        len(rep.failing_waypoints),
        len(rep.near_limit_waypoints),
        len(rep.collision_waypoints),
    )
    head = (
        f"**reachable**: all {total} waypoints"
        if rep.reachable
        else f"**not reachable**: {nf} of {total} waypoints unreachable"
        + (f", {nc} in collision" if nc else "")
    )
    rows = [
        ("unreachable / at limits", f"{nf}: {index_ranges(rep.failing_waypoints)}"),
        (
            f"near joint limits (< {np.rad2deg(NEAR_LIMIT_RAD):.1f}°)",
            f"{nn}: {index_ranges(rep.near_limit_waypoints)}",
        ),
        ("in collision", f"{nc}: {index_ranges(rep.collision_waypoints)}"),
        (
            "worst error",
            f"{rep.worst_position_error_mm:.3f} mm / {rep.worst_orientation_error_deg:.3f} °",
        ),
        ("joint-limit margin", f"{np.rad2deg(rep.joint_limit_margin):.2f} °"),
    ]
    return head + "\n\n| | |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def _move_text(sug: PlacementSuggestion) -> str:
    move = ", ".join(f"{v:+.2f}" for v in sug.offset_m)
    return f"moved ({move}) m, yaw {sug.yaw_deg:+.0f}°"


def auto_placement_head(sug: PlacementSuggestion, total: int) -> str:
    """What Solve IK's automatic placement search did (markdown, one line)."""
    (n0, _), (n1, _) = placement_measure(sug.start_report), placement_measure(sug.report)
    if sug.improved:
        return (
            f"**Auto placement applied**: unreachable waypoints {n0} → {n1} of {total} "
            f"({_move_text(sug)}; {sug.seconds:.1f} s)"
        )
    return (
        f"**Auto placement**: no better placement found in {sug.seconds:.1f} s; "
        f"the current one is kept ({n0} of {total} unreachable)"
    )


def suggestion_head(sug: PlacementSuggestion, total: int) -> str:
    """What Suggest placement did (markdown, one line)."""
    (n0, _), (n1, _) = placement_measure(sug.start_report), placement_measure(sug.report)
    if sug.improved:
        head = (
            f"**Suggestion applied**: unreachable waypoints {n0} → {n1} of {total} "
            f"({_move_text(sug)})"
        )
    elif sug.start_report.reachable:
        head = f"**Already reachable**: all {total} waypoints; the placement is kept"
    else:
        head = (
            f"**No better placement found**: the current one is kept ({n0} of {total} unreachable)"
        )
    return head + f"; {sug.tried} placements scored, {sug.verified} IK checks, {sug.seconds:.1f} s"
