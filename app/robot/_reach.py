"""Replay a planned pose trajectory with a placement, reachability reports, placement search."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace

import numpy as np

from tsvec_core._errors import TsvecInputError

from ._ik import IkConfig, IkResult, solve_ik
from ._model import PandaModel
from ._placement import Placement, poses_to_tool_targets

NEAR_LIMIT_RAD = 0.05


def replay_ik(
    model: PandaModel,
    placement: Placement,
    poses: np.ndarray,
    config: IkConfig | None = None,
    **overrides,
) -> IkResult:
    """IK for planner poses (T, 7) ``[x,y,z,qw,qx,qy,qz]`` (mesh frame, mesh units, z outward)
    with the object at ``placement``; see :func:`app.robot.solve_ik` for ``config``/overrides.

    The model's object (if any) must have been built with ``placement.scale``.
    """
    if model.has_object and abs(model.object_scale - placement.scale) > 1e-12 * placement.scale:
        raise TsvecInputError(
            f"placement: scale {placement.scale} differs from the model's object scale "
            f"{model.object_scale}; rebuild with model.with_object(mesh, placement.scale)"
        )
    targets = poses_to_tool_targets(placement, np.asarray(poses, float))
    return solve_ik(model, targets, config, object_pose=placement.T_base_object, **overrides)


@dataclass
class ReachReport:
    """Which waypoints a placement can track.

    Attributes:
        reachable: every waypoint within tolerance, no joint outside its limits, no collision.
        waypoint_ok: (T,) per-waypoint acceptance (errors and joint limits).
        failing_waypoints: indices (into the checked waypoints' original numbering) not ok.
        near_limit_waypoints: indices whose joint-limit margin is below 0.05 rad.
        collision_waypoints: indices with a robot–object/table penetration.
        worst_position_error_mm, worst_orientation_error_deg, joint_limit_margin (rad).
        checked: (T,) original indices of the checked waypoints (all, or every ``stride``-th).
        result: the underlying :class:`IkResult` (on the checked waypoints).
        placement: the placement checked.
    """

    reachable: bool
    waypoint_ok: np.ndarray
    failing_waypoints: np.ndarray
    near_limit_waypoints: np.ndarray
    collision_waypoints: np.ndarray
    worst_position_error_mm: float
    worst_orientation_error_deg: float
    joint_limit_margin: float
    checked: np.ndarray
    result: IkResult
    placement: Placement

    def summary(self) -> str:
        r = self
        s = (
            f"reachable: {'yes' if r.reachable else 'NO'}; worst error "
            f"{r.worst_position_error_mm:.3f} mm / {r.worst_orientation_error_deg:.3f} deg; "
            f"joint-limit margin {np.rad2deg(r.joint_limit_margin):.2f} deg"
        )
        if len(r.failing_waypoints):
            s += f"; {len(r.failing_waypoints)} waypoints out of reach or at joint limits"
        if len(r.collision_waypoints):
            s += f"; {len(r.collision_waypoints)} waypoints in collision"
        return s


def check_reachability(
    model: PandaModel,
    placement: Placement,
    poses: np.ndarray,
    config: IkConfig | None = None,
    *,
    stride: int = 1,
    **overrides,
) -> ReachReport:
    """Run the IK for ``poses`` (every ``stride``-th one) at ``placement`` and report.

    With ``stride > 1`` the velocity limit is dropped (the sub-sampled steps are not the real
    ones) and more iterations per waypoint are allowed.
    """
    poses = np.asarray(poses, float)
    idx = np.arange(0, len(poses), max(1, int(stride)))
    if stride > 1:
        overrides = {"velocity_limit": False, "max_iters_per_waypoint": 100} | overrides
    res = replay_ik(model, placement, poses[idx], config, **overrides)
    margins = res.joint_limit_margin_per_waypoint
    return ReachReport(
        reachable=res.reachable,
        waypoint_ok=res.waypoint_ok,
        failing_waypoints=idx[~res.waypoint_ok],
        near_limit_waypoints=idx[margins < NEAR_LIMIT_RAD],
        collision_waypoints=idx[res.collision_waypoints] if res.collisions else idx[:0],
        worst_position_error_mm=float(res.position_error_mm.max()),
        worst_orientation_error_deg=float(res.orientation_error_deg.max()),
        joint_limit_margin=res.joint_limit_margin,
        checked=idx,
        result=res,
        placement=placement,
    )


@dataclass
class PlacementSuggestion:
    """Result of :func:`suggest_placement`.

    Attributes:
        placement: the suggested placement (the best one tried if none is fully reachable).
        report: its full (every waypoint) :class:`ReachReport`.
        found: whether ``report.reachable``.
        offset_m: (3,) translation from the start placement (base frame, m).
        yaw_deg: yaw about the vertical axis through the path centre, from the start placement.
        tried: number of candidate placements evaluated.
        seconds: wall time of the search.
    """

    placement: Placement
    report: ReachReport
    found: bool
    offset_m: np.ndarray
    yaw_deg: float
    tried: int
    seconds: float


def suggest_placement(
    model: PandaModel,
    poses: np.ndarray,
    start: Placement,
    config: IkConfig | None = None,
    *,
    dx: tuple[float, ...] = (0.0, -0.05, 0.05, -0.1, 0.1, 0.15, -0.15, 0.2),
    dy: tuple[float, ...] = (0.0, -0.1, 0.1, -0.2, 0.2),
    dz: tuple[float, ...] = (0.0, 0.05, -0.05, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3, -0.4),
    yaw_deg: tuple[float, ...] = (0.0, -30.0, 30.0, -60.0, 60.0, 90.0, -90.0, 180.0),
    subsample: int = 20,
    max_candidates: int = 300,
    time_budget_s: float = 60.0,
) -> PlacementSuggestion:
    """Search translations ``dx, dy, dz`` (m, base frame) and yaws (deg, about the vertical
    through the path centre) of ``start`` for a placement that makes every waypoint reachable.

    Candidates are tried smallest move first (cost ‖Δ‖/0.1 m + |yaw|/45°), each on about
    ``subsample`` evenly spaced waypoints; a candidate that passes is checked on all waypoints
    and returned when that passes too. Otherwise the best candidate found (fewest failing
    sub-sampled waypoints, then largest joint-limit margin) is returned with ``found=False``.
    """
    t0 = time.perf_counter()
    poses = np.asarray(poses, float)
    stride = max(1, len(poses) // max(1, subsample))
    pivot = start.to_base(0.5 * (poses[:, :3].min(0) + poses[:, :3].max(0)))
    cands = sorted(
        itertools.product(dx, dy, dz, yaw_deg),
        key=lambda c: np.linalg.norm(c[:3]) / 0.1 + abs(c[3]) / 45.0,
    )[:max_candidates]
    cfg = config or IkConfig()
    best = None
    tried = 0
    for cx, cy, cz, cyaw in cands:
        if time.perf_counter() - t0 > time_budget_s:
            break
        tried += 1
        pl = start.moved((cx, cy, cz), cyaw, pivot=pivot)
        rep = check_reachability(model, pl, poses, replace(cfg, n_seeds=3), stride=stride)
        score = (len(rep.failing_waypoints) + len(rep.collision_waypoints), -rep.joint_limit_margin)
        if best is None or score < best[0]:
            best = (score, pl, (cx, cy, cz, cyaw))
        if rep.reachable:
            full = check_reachability(model, pl, poses, cfg)
            if full.reachable:
                return PlacementSuggestion(
                    pl, full, True, np.array([cx, cy, cz]), cyaw, tried, time.perf_counter() - t0
                )
    assert best is not None
    _, pl, (cx, cy, cz, cyaw) = best
    full = check_reachability(model, pl, poses, cfg)
    return PlacementSuggestion(
        pl, full, full.reachable, np.array([cx, cy, cz]), cyaw, tried, time.perf_counter() - t0
    )
