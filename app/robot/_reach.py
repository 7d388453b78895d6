"""Replay a planned pose trajectory with a placement, reachability reports, placement search."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tsvec_core import TsvecInputError, so3_matrix_from_wxyz, so3_wxyz_from_matrix

from ._ik import IkConfig, IkResult, solve_ik
from ._model import PandaModel
from ._placement import Placement, poses_to_tool_targets
from ._reachmap import object_distance, proxy_scores, reach_map

NEAR_LIMIT_RAD = 0.05


def replay_ik(
    model: PandaModel,
    placement: Placement,
    Ts_mesh_waypoint: np.ndarray,
    config: IkConfig | None = None,
    **overrides,
) -> IkResult:
    """IK for the planned tool poses ``Ts_mesh_waypoint`` (T, 7) ``wxyz_xyz`` (mesh frame, mesh
    units, z outward) with the object at ``placement``; see :func:`app.robot.solve_ik` for
    ``config``/overrides.

    The model's object (if any) must have been built with ``placement.scale``.
    """
    if model.has_object and abs(model.object_scale - placement.scale) > 1e-12 * placement.scale:
        raise TsvecInputError(
            f"placement: scale {placement.scale} differs from the model's object scale "
            f"{model.object_scale}; rebuild with model.with_object(mesh, placement.scale)"
        )
    Ts_base_tool = poses_to_tool_targets(placement, np.asarray(Ts_mesh_waypoint, float))
    return solve_ik(model, Ts_base_tool, config, T_base_mesh=placement.T_base_mesh, **overrides)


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
    Ts_mesh_waypoint: np.ndarray,
    config: IkConfig | None = None,
    *,
    stride: int = 1,
    **overrides,
) -> ReachReport:
    """Run the IK for ``Ts_mesh_waypoint`` (every ``stride``-th one) at ``placement`` and report.

    With ``stride > 1`` the velocity limit is dropped (the sub-sampled steps are not the real
    ones) and more iterations per waypoint are allowed.
    """
    Ts_mesh_waypoint = np.asarray(Ts_mesh_waypoint, float)
    idx = np.arange(0, len(Ts_mesh_waypoint), max(1, int(stride)))
    if stride > 1:
        overrides = {"velocity_limit": False, "max_iters_per_waypoint": 100} | overrides
    res = replay_ik(model, placement, Ts_mesh_waypoint[idx], config, **overrides)
    return report_from_result(res, placement, idx)


def report_from_result(
    res: IkResult, placement: Placement, checked: np.ndarray | None = None
) -> ReachReport:
    """The :class:`ReachReport` of an IK result (e.g. of :func:`replay_ik`); ``checked``: the
    original indices of its waypoints (default: all)."""
    idx = np.arange(len(res.t)) if checked is None else np.asarray(checked, int)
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


def placement_measure(rep: ReachReport) -> tuple[int, float]:
    """The real-IK measure a placement is judged by (lower is better): ``(unreachable,
    error)``, where *unreachable* counts the waypoints not ok (errors, joint limits) or in
    collision, and *error* is the mean position error (mm) plus the mean orientation error
    (deg), i.e. each in units of its acceptance tolerance (1 mm, 1°)."""
    bad = np.union1d(rep.failing_waypoints, rep.collision_waypoints)
    res = rep.result
    return int(len(bad)), float(res.position_error_mm.mean() + res.orientation_error_deg.mean())


def is_better(a: ReachReport, b: ReachReport, tol: float = 1e-3) -> bool:
    """Whether ``a`` beats ``b`` by :func:`placement_measure`: fewer unreachable waypoints, or
    as many and a mean error lower by more than ``tol``. Reports on different waypoint sets
    (strides) are not comparable."""
    if not np.array_equal(a.checked, b.checked):
        raise ValueError("is_better: the reports checked different waypoints")
    (na, ea), (nb, eb) = placement_measure(a), placement_measure(b)
    return na < nb or (na == nb and ea < eb - tol)


@dataclass
class PlacementSuggestion:
    """Result of :func:`suggest_placement`.

    Attributes:
        placement: the best placement found; ``start`` itself when nothing beat it.
        report: its full (every waypoint) :class:`ReachReport`, real IK.
        start_report: the start placement's full report (what ``report`` is compared with).
        improved: ``report`` is better than ``start_report`` (:func:`is_better`), i.e. the
            suggestion is worth applying; never True for a worse placement.
        found: ``report.reachable``.
        offset_m: (3,) move of the path centre from the start placement (base frame, m).
        yaw_deg: yaw about the vertical through the path centre, from the start placement.
        tried: candidates scored with the reachability map.
        verified: candidates run through the real IK (besides the start).
        seconds: wall time of the search.
        checks: per verified candidate: ``yaw_deg``, ``rho_m``, ``height_m`` (path centre),
            ``proxy`` (map score), ``unreachable`` (real IK; a lower bound when ``stopped``).
        stage_s: wall time (s) per stage: ``start`` (real IK at start), ``map`` (reachability
            map and object distance grid; ~0 once cached), ``proxy``, ``verify``.
    """

    placement: Placement
    report: ReachReport
    start_report: ReachReport
    improved: bool
    found: bool
    offset_m: np.ndarray
    yaw_deg: float
    tried: int
    verified: int
    seconds: float
    checks: list[dict] = field(default_factory=list)
    stage_s: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One line: before → after and what it cost."""
        (n0, e0), (n1, e1) = placement_measure(self.start_report), placement_measure(self.report)
        T = len(self.report.checked)
        what = (
            f"moved ({', '.join(f'{v:+.3f}' for v in self.offset_m)}) m, yaw "
            f"{self.yaw_deg:+.0f} deg"
            if self.improved
            else "no better placement found: kept the current one"
        )
        return (
            f"{what}; unreachable waypoints {n0} -> {n1} of {T}, mean error {e0:.2f} -> "
            f"{e1:.2f} (mm + deg); {self.tried} placements scored, {self.verified} checked "
            f"with the IK, {self.seconds:.1f} s"
        )


# The search grid (see suggest_placement): path-centre distance from the base axis and height
# above the table (m), yaw steps (deg).
_RHO = np.arange(0.20, 0.851, 0.05)
_H_STEP = 0.05
_H_MAX = 1.05
_YAWS = np.arange(-180.0, 180.0, 15.0)
_RHO_BANDS = (0.35, 0.5)  # strata of the IK checks: distance bands (m) ...
_BOTTOM_BANDS = (0.2, 0.45)  # ... and bands of the object's bottom above the table (m)
N_EXPLORE = 6  # strata checked before a local search from the best so far
BASE_CLEARANCE = 0.15  # m: the object keeps this far from the base axis (link0 is 0.11 m wide)


def suggest_placement(
    model: PandaModel,
    Ts_mesh_waypoint: np.ndarray,
    start: Placement,
    config: IkConfig | None = None,
    *,
    time_budget_s: float = 5.0,
    max_verified: int = 40,
    map_waypoints: int = 32,
    start_report: ReachReport | None = None,
) -> PlacementSuggestion:
    """Search an upright move (translation, yaw about the vertical) of ``start`` that makes
    more waypoints reachable; never returns a placement worse than ``start`` by the real IK.

    1. The real IK at ``start`` (every waypoint; or ``start_report`` when the caller has it).
    2. A grid of candidates (yaw of the object about the vertical through the path centre in
       15° steps, the path centre's distance 0.2–0.85 m from the base axis and its height, the
       object's bottom on or above the table and 0.15 m off the base axis) scored with the
       reachability map (:mod:`app.robot._reachmap`) on ``map_waypoints`` evenly spaced
       waypoints. Joint 1 makes the map the same at every azimuth, so the grid is searched at
       the start's azimuth only.
    3. The best 300 are rescored with the collision proxy (arm points against the object,
       joint 1's limits); the best of each stratum (45° of yaw × distance band × height band)
       is kept, ``max_verified`` at most, in a round robin over the height bands.
    4. The real IK on every waypoint, in that order, each check stopped as soon as it cannot
       beat the best so far; after a few strata a local search (±15°, ±5 cm, then half) from
       the best; until one is fully reachable or ``time_budget_s`` (the IK checks stop at that
       deadline). The best by :func:`placement_measure` wins if it beats ``start``; a stopped
       check never wins. See docs/robot.md ("Placement search") for the measured effect.
    """
    t0 = time.perf_counter()
    cfg = config or IkConfig()
    Ts_mesh_waypoint = np.asarray(Ts_mesh_waypoint, float)
    T = len(Ts_mesh_waypoint)
    if start_report is None or len(start_report.checked) != T:
        start_report = check_reachability(model, start, Ts_mesh_waypoint, cfg)
    best_rep, best = start_report, (start, np.zeros(3), 0.0)
    tried = verified = 0
    checks: list[dict] = []
    stage_s: dict[str, float] = {"start": time.perf_counter() - t0}
    t_stage = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t_stage
        now = time.perf_counter()
        stage_s[name] = stage_s.get(name, 0.0) + now - t_stage
        t_stage = now

    def done(rep: ReachReport, choice) -> PlacementSuggestion:
        improved = rep is not start_report
        pl, off, yaw = choice
        lap("verify" if "proxy" in stage_s else "proxy")
        return PlacementSuggestion(
            pl, rep, start_report, improved, rep.reachable, off, yaw, tried, verified,
            time.perf_counter() - t0, checks, stage_s,
        )  # fmt: skip

    if start_report.reachable or T == 0:
        return done(start_report, best)

    rm = reach_map(model)
    dist = object_distance(model)
    lap("map")
    L = model.pen_length
    lo, hi = Ts_mesh_waypoint[:, 4:].min(0), Ts_mesh_waypoint[:, 4:].max(0)
    c0 = start.to_base((0.5 * (lo + hi))[None])[0]
    alpha0 = float(np.arctan2(c0[1], c0[0]))
    z_mesh = so3_matrix_from_wxyz(Ts_mesh_waypoint[:, :4])[:, :, 2]
    n_base = z_mesh @ start.rotation.T  # outward normals in the base frame
    q_rel = start.to_base(Ts_mesh_waypoint[:, 4:]) - c0  # waypoints relative to the path centre
    f_rel = q_rel + L * n_base  # flange = tip + L·normal (the pen axis is −normal)
    if model.has_object:
        hull = model.object_mesh.convex_hull.vertices
        v_rel = hull @ start.rotation.T + start.translation - c0
    else:
        v_rel = np.vstack([q_rel, q_rel])  # no object: keep the path above the table
    h_min = -float(v_rel[:, 2].min())  # path-centre height putting the bottom on the table

    def cands(yaw_deg, rho, h, alpha):
        """Candidate arrays: (C,) parameters → yaw about the pivot (rad), centre (C, 3)."""
        g = np.deg2rad(yaw_deg) + alpha - alpha0
        c = np.stack([rho * np.cos(alpha), rho * np.sin(alpha), h], -1)
        return g, c

    def rotz(g, v):  # (C,), (W, 3) → (C, W, 3)
        cg, sg = np.cos(g)[:, None], np.sin(g)[:, None]
        return np.stack([cg * v[:, 0] - sg * v[:, 1], sg * v[:, 0] + cg * v[:, 1],
                         np.broadcast_to(v[:, 2], (len(g), len(v)))], -1)  # fmt: skip

    def feasible(g, c):
        vb = rotz(g, v_rel[:: max(1, len(v_rel) // 64)]) + c[:, None]
        return (vb[:, :, 2].min(1) >= -1e-9) & (
            np.hypot(vb[:, :, 0], vb[:, :, 1]).min(1) >= BASE_CLEARANCE
        )

    def score(g, c, idx, collisions):
        f = rotz(g, f_rel[idx]) + c[:, None]
        a = -rotz(g, n_base[idx])
        if not collisions:
            return proxy_scores(rm, f, a).key(False)
        # T_base_mesh of each candidate (what _candidate builds, vectorised): the start yawed
        # by g about the vertical through c0, then c0 moved to c.
        R_bm = np.swapaxes(rotz(g, start.rotation.T), 1, 2)  # Rz(g) @ R_start, (C, 3, 3)
        t_bm = rotz(g, (start.translation - c0)[None])[:, 0] + c
        Ts_base_mesh = np.concatenate([so3_wxyz_from_matrix(R_bm), t_bm], -1)
        return proxy_scores(rm, f, a, Ts_base_mesh, dist).key(True)

    # 2. coarse grid, reachability only, at the canonical azimuth 0 (the map's symmetry)
    idx_a = np.unique(np.linspace(0, T - 1, min(T, map_waypoints)).round().astype(int))
    hs = np.arange(h_min, max(h_min, _H_MAX) + 1e-9, _H_STEP)
    Y, Rr, H = (a.ravel() for a in np.meshgrid(_YAWS, _RHO, hs, indexing="ij"))
    g, c = cands(Y, Rr, H, 0.0)
    keep = feasible(g, c)
    Y, Rr, H = Y[keep], Rr[keep], H[keep]
    tried += len(Y)
    if len(Y) == 0:
        return done(start_report, best)
    # 3. the best 300 by reachability get the collision proxy at the start's azimuth (and in
    # front of the robot when the start is far to the side: joint 1's limits)
    sa = score(*cands(Y, Rr, H, 0.0), idx_a, False)
    top = np.argsort(-sa, kind="stable")[:300]
    alphas = [alpha0] + ([0.0] if abs(alpha0) > np.deg2rad(30) else [])
    pool = []  # (score, yaw, rho, h, alpha)
    for al in alphas:
        sb = score(*cands(Y[top], Rr[top], H[top], al), idx_a, True)
        pool += [(s, y, r, h, al) for s, y, r, h in zip(sb, Y[top], Rr[top], H[top], strict=True)]
    # The map cannot see the sequential IK's drift into joint limits, so the IK checks are
    # spread out: the best candidate of each stratum (45° of yaw × distance band × height of
    # the object's bottom band), strata ordered by that candidate's score.
    strata: dict[tuple, tuple] = {}
    for e in pool:
        bottom = e[3] - h_min
        key = (int(((e[1] + 180) % 360) // 45), int(np.digitize(e[2], _RHO_BANDS)),
               int(np.digitize(bottom, _BOTTOM_BANDS)), e[4])  # fmt: skip
        if key not in strata or e[0] > strata[key][0]:
            strata[key] = e
    # Round robin over the bottom-height bands: the map scores a low object worse than the IK
    # does (its table clearance is conservative), so no band may wait behind another.
    bands: dict[int, list] = {}
    for k, e in sorted(strata.items(), key=lambda kv: -kv[1][0]):
        bands.setdefault(k[2], []).append(e)
    queues = sorted(bands.values(), key=lambda q: -q[0][0])
    short = [q[i] for i in range(max(map(len, queues), default=0)) for q in queues if i < len(q)]
    short = short[:max_verified]
    lap("proxy")
    # 4. real IK, every waypoint, in that order; then a local search around the best
    # The next check's cost, for the budget. Until a candidate is timed: the start's time per IK
    # step × the steps of a first check (~2 per tracked waypoint, 30 per failing one, stopped
    # after a quarter of the start's unreachable count).
    res0 = start_report.result
    per_step = float(res0.solve_time_s) / max(1, int(np.sum(res0.iterations)))
    per_check = per_step * (2 * T + 30 * max(1, placement_measure(start_report)[0] // 4))
    recent: list[float] = []

    def verify(y: float, r: float, h: float, al: float, sc: float, limit: int) -> bool | None:
        """Real IK at one candidate, stopped after ``limit`` failing waypoints. Returns None
        when the time budget does not allow it, else whether the IK was stopped."""
        nonlocal best_rep, best, per_check, verified
        if time.perf_counter() - t0 + per_check > time_budget_s:
            return None
        g1, c1 = cands(np.array([y]), np.array([r]), np.array([h]), al)
        if not feasible(g1, c1)[0]:
            return False
        pl = _candidate(start, c0, g1[0], c1[0])
        t1 = time.perf_counter()
        # The IK stops at ``limit`` failing waypoints (the costly part); the collision check,
        # cheap in comparison, only where the candidate can no longer beat the best.
        rep = check_reachability(
            model, pl, Ts_mesh_waypoint, cfg, stop_after_failures=limit,
            stop_after_unreachable=placement_measure(best_rep)[0], deadline=t0 + time_budget_s,
        )  # fmt: skip
        recent.append(time.perf_counter() - t1)
        # The IK itself stops at the deadline; this estimate only avoids starting a check that
        # would be cut short: the mean of the last three (local-search checks cost alike).
        per_check = float(np.mean(recent[-3:]))
        verified += 1
        stopped = bool(rep.result.stopped)
        checks.append(
            dict(yaw_deg=float(y), rho_m=float(r), height_m=float(h), proxy=float(sc),
                 unreachable=placement_measure(rep)[0], stopped=stopped)
        )  # fmt: skip
        # A stopped IK (failures or the deadline) has no collision check: never a winner.
        if not stopped and is_better(rep, best_rep):
            best_rep, best = rep, (pl, c1[0] - c0, float(np.rad2deg(g1[0])))
            best_params[:] = [y, r, h, al]
        return stopped

    best_params: list[float] = []
    n0 = placement_measure(start_report)[0]

    def explore(queue: list) -> bool:
        """IK checks of ``queue`` in order; False when out of time. A candidate with more
        failing waypoints than the best so far cannot win, so its IK stops there; stopping
        still costs those waypoints (up to 30 IK steps each), so while nothing beats the start
        candidates are first stopped at a quarter of its count, the stopped ones then run again
        at half, then at the full count."""
        pending = queue
        for frac in (0.25, 0.5, 1.0):
            again = []
            for sc, y, r, h, al in pending:
                if best_rep.reachable:
                    return True
                n_best = placement_measure(best_rep)[0]
                limit = n_best if best_params else min(n_best, max(1, int(frac * n0)))
                stopped = verify(y, r, h, al, sc, limit)
                if stopped is None:
                    return False
                if stopped and limit < n_best:
                    again.append((sc, y, r, h, al))
            if best_params:
                return True
            pending = again
        return True

    def local_search() -> bool:
        """Coordinate steps (15°, 5 cm, then half) from the best; False when out of time."""
        seen = {tuple(np.round([c["yaw_deg"], c["rho_m"], c["height_m"]], 4)) for c in checks}
        for step in (1.0, 0.5):
            moved = bool(best_params)
            while moved and not best_rep.reachable:
                moved = False
                y0, r0, h0, al = best_params
                for dy, dr, dh in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1),
                                   (0, 0, -1)):  # fmt: skip
                    cand = (y0 + 15 * step * dy, r0 + 0.05 * step * dr, h0 + 0.05 * step * dh)
                    if tuple(np.round(cand, 4)) in seen:
                        continue
                    seen.add(tuple(np.round(cand, 4)))
                    before = best_params[:3]
                    n_best = placement_measure(best_rep)[0]
                    if verify(*cand, al, float("nan"), n_best) is None:
                        return False
                    if best_params[:3] != before:
                        moved = True
                        break
        return True

    # The first strata, then (once something beats the start) a local search from the best,
    # then the remaining strata, as long as the time budget lasts.
    head, tail = short[:N_EXPLORE], short[N_EXPLORE:]
    if explore(head) and (not best_params or local_search()) and explore(tail):
        local_search()
    return done(best_rep, best)


def _candidate(start: Placement, pivot: np.ndarray, yaw_rad: float, centre: np.ndarray):
    """``start`` yawed by ``yaw_rad`` about the vertical through ``pivot``, then moved so that
    ``pivot`` lands on ``centre``."""
    return start.moved(np.asarray(centre) - pivot, float(np.rad2deg(yaw_rad)), pivot=pivot)
