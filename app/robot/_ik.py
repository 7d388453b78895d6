"""Sequential differential IK with mink along a tool-target trajectory, and collision checks.

For waypoint k the joints start from waypoint k−1's solution (warm start) and take damped
least-squares QP steps (mink) on

    min_Δq  ‖W_f (J_f Δq + e_f)‖² + ‖w_p (Δq + q − q_home)‖² + (λ + μ_f) ‖Δq‖²
    s.t.    ConfigurationLimit (q_lo ≤ q + Δq ≤ q_hi), |Δq| ≤ v_max Δt_k (VelocityLimit)

where ``e_f`` is the body-frame twist error of the pen-tip site (mink ``FrameTask``), until the
pen tip is within ``tol_mm`` / ``tol_deg`` of the target or ``max_iters_per_waypoint`` steps.
With ``free_pen_roll`` (default) the rotation about the pen axis is left free (orientation cost
0 on the body z component) and the orientation error is the angle between the pen axis and the
target axis; otherwise it is the full rotation angle. Time stamps: ``Δt_k = max(‖Δp_k‖ /
tool_speed, Δθ_k / tool_angular_speed, dt_min)``, ``t_0 = 0``.

A waypoint is **ok** when its position error ≤ ``reach_tol_mm``, its orientation error ≤
``reach_tol_deg`` and no joint is outside its limits; the trajectory is **reachable** when every
waypoint is ok and no robot geom (the pen tip excepted) penetrates the object.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace

import mink
import mujoco
import numpy as np

from tsvec_core import TsvecInputError, so3_matrix_from_wxyz

from ._model import OBJECT_GEOM, TABLE_GEOM, PandaModel, collision_points


@dataclass(frozen=True)
class IkConfig:
    """IK settings (see the module docstring for the meaning)."""

    tool_speed: float = 0.05  # m/s along the path (time stamps)
    tool_angular_speed: float = 1.0  # rad/s, bounds Δt for pure re-orientations
    dt_min: float = 1e-3  # s
    position_cost: float = 1.0
    orientation_cost: float = 0.5  # per rad vs 1 per m: a 1° error costs about as much as 9 mm
    free_pen_roll: bool = True
    posture_cost: float = 1e-3
    posture_target: str = "first"  # "first": the first waypoint's solution; "home": q_home
    n_seeds: int = 6  # start configurations tried for the first waypoint (besides q_home)
    damping: float = 1e-6  # global Levenberg–Marquardt damping λ
    lm_damping: float = 1e-3  # error-dependent FrameTask damping μ_f
    max_iters_per_waypoint: int = 30
    max_iters_first: int = 400  # the approach from q_home to the first waypoint
    tol_mm: float = 0.05  # convergence (stop iterating)
    tol_deg: float = 0.05
    reach_tol_mm: float = 1.0  # acceptance (reachable)
    reach_tol_deg: float = 1.0
    velocity_limit: bool = True
    check_collisions: bool = True
    collision_depth_m: float = 5e-4  # contacts shallower than this are not reported
    solver: str = "daqp"

    def __post_init__(self) -> None:
        for name in ("tool_speed", "tool_angular_speed", "dt_min", "tol_mm", "tol_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise TsvecInputError(f"{name}: must be a positive number, got {v}")
        if self.posture_target not in ("first", "home"):
            raise TsvecInputError(f"posture_target: 'first' or 'home', got {self.posture_target!r}")
        for name in ("max_iters_per_waypoint", "max_iters_first"):
            if int(getattr(self, name)) < 1:
                raise TsvecInputError(f"{name}: must be >= 1, got {getattr(self, name)}")


@dataclass
class IkResult:
    """Joint trajectory and its tracking quality.

    Attributes (T waypoints):
        joint_names: the 7 joint names (columns of ``q``).
        t: (T,) time stamps (s).
        q: (T, 7) joint positions (rad).
        position_error_mm: (T,) ‖p_tip − p_target‖ in mm.
        orientation_error_deg: (T,) pen-axis angle (free roll) or full rotation angle, degrees.
        joint_limit_margin: worst min(q − q_lo, q_hi − q) over the trajectory (rad; < 0: violated).
        joint_limit_margin_per_waypoint: (T,) the same per waypoint.
        collisions: ``[(waypoint, robot_geom, "object" | "table", depth_m), ...]`` penetrations.
        waypoint_ok: (T,) error and joint-limit acceptance per waypoint.
        reachable: all waypoints ok and no collision.
        tip_positions: (T, 3) pen-tip positions in the base frame (m), by forward kinematics.
        targets: (T, 7) the wxyz_xyz tool targets (base frame) that were tracked.
        iterations: (T,) IK steps taken per waypoint.
        max_velocity_ratio: max over k, j of |q_k − q_{k−1}| / (v_max Δt_k) (> 1: too fast).
        solve_time_s: wall time of the IK loop (without collision checks).
        stopped: the IK or its collision check stopped early (``stop_after_failures`` or
            ``deadline``): the figures are incomplete, the result only says "not better".
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    position_error_mm: np.ndarray
    orientation_error_deg: np.ndarray
    joint_limit_margin: float
    joint_limit_margin_per_waypoint: np.ndarray
    collisions: list[tuple[int, str, str, float]]
    waypoint_ok: np.ndarray
    reachable: bool
    tip_positions: np.ndarray
    targets: np.ndarray
    iterations: np.ndarray
    max_velocity_ratio: float
    solve_time_s: float
    config: IkConfig = field(default_factory=IkConfig)
    stopped: bool = False

    @property
    def failing_waypoints(self) -> np.ndarray:
        """Indices of waypoints that are not ok (errors or joint limits)."""
        return np.flatnonzero(~self.waypoint_ok)

    @property
    def collision_waypoints(self) -> np.ndarray:
        return np.unique(np.array([c[0] for c in self.collisions], dtype=int))

    def summary(self) -> str:
        """One paragraph with the error figures (what ``tsvec ik`` prints)."""
        T = len(self.t)
        lines = [
            f"waypoints: {T}, duration {self.t[-1]:.2f} s, "
            f"reachable: {'yes' if self.reachable else 'NO'}",
            f"position error: max {self.position_error_mm.max():.3f} mm, "
            f"mean {self.position_error_mm.mean():.3f} mm",
            f"orientation error: max {self.orientation_error_deg.max():.3f} deg, "
            f"mean {self.orientation_error_deg.mean():.3f} deg",
            f"joint-limit margin (worst): {np.rad2deg(self.joint_limit_margin):.2f} deg, "
            f"max joint speed / limit: {self.max_velocity_ratio:.2f}",
            f"collisions: {len(self.collision_waypoints)} waypoints"
            + (
                f" (first: {self.collisions[0][0]}, {self.collisions[0][1]} with "
                f"{self.collisions[0][2]})"
                if self.collisions
                else ""
            ),
        ]
        bad = self.failing_waypoints
        if len(bad):
            shown = ", ".join(str(i) for i in bad[:20]) + (" ..." if len(bad) > 20 else "")
            lines.append(f"failing waypoints ({len(bad)}): {shown}")
        return "\n".join(lines)


def _rotation_angle_deg(R_err: np.ndarray) -> float:
    c = np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.rad2deg(np.arccos(c)))


def _tool_errors(
    R: np.ndarray, p: np.ndarray, R_t: np.ndarray, p_t: np.ndarray, free_roll: bool
) -> tuple[float, float]:
    """(position error mm, orientation error deg) of the tool pose (R, p) against (R_t, p_t)."""
    pos = 1e3 * float(np.linalg.norm(p - p_t))
    if free_roll:
        c = float(np.clip(R[:, 2] @ R_t[:, 2], -1.0, 1.0))
        return pos, float(np.rad2deg(np.arccos(c)))
    return pos, _rotation_angle_deg(R_t.T @ R)


def time_stamps(targets: np.ndarray, config: IkConfig) -> np.ndarray:
    """(T,) time stamps for (T, 7) wxyz_xyz targets at the configured tool speeds."""
    p = targets[:, 4:]
    R = so3_matrix_from_wxyz(targets[:, :4])
    dp = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cosang = np.clip((np.einsum("kij,kij->k", R[1:], R[:-1]) - 1.0) / 2.0, -1.0, 1.0)
    dth = np.arccos(cosang)
    dt = np.maximum.reduce(
        [dp / config.tool_speed, dth / config.tool_angular_speed, np.full_like(dp, config.dt_min)]
    )
    return np.concatenate([[0.0], np.cumsum(dt)])


def _first_seeds(
    model: PandaModel, R0: np.ndarray, p0: np.ndarray, n_seeds: int, free_roll: bool
) -> list[np.ndarray]:
    """Start configurations for the approach to the first waypoint.

    A pool of configurations (a grid over the "planar" family q3 = q5 = 0 with q1 turned toward
    the target, plus fixed pseudo-random ones; reproducible) is ranked by the forward-kinematics
    distance ‖Δp‖ + 0.1 m/rad · angle of its tool pose to the target; q_home turned toward the
    target and the ``n_seeds`` closest are returned. This keeps one damped-least-squares descent
    from being stuck in a poor elbow/wrist branch.
    """
    q_lo, q_hi = model.q_lower, model.q_upper
    yaw = float(np.clip(np.arctan2(p0[1], p0[0]), q_lo[0] + 0.05, q_hi[0] - 0.05))
    home = model.q_home.copy()
    home[0] = yaw
    g2, g4, g6 = np.meshgrid(
        np.linspace(-1.2, 1.4, 7), np.linspace(-2.9, -0.4, 7), np.linspace(0.2, 3.6, 9)
    )
    n = g2.size
    pool = np.tile(np.array([yaw, 0, 0, 0, 0, 0, np.pi / 4]), (n, 1))
    pool[:, 1], pool[:, 3], pool[:, 5] = g2.ravel(), g4.ravel(), g6.ravel()
    rng = np.random.default_rng(12345)
    rand = rng.uniform(q_lo + 0.2, q_hi - 0.2, size=(96, 7))
    rand[:, 0] = yaw + rng.uniform(-0.6, 0.6, 96)
    pool = np.clip(np.vstack([pool, rand]), q_lo, q_hi)
    cost = np.empty(len(pool))
    for i, q in enumerate(pool):
        R, p = model.tool_pose(q)
        e_p, e_o = _tool_errors(R, p, R0, p0, free_roll)
        cost[i] = 1e-3 * e_p + 0.1 * np.deg2rad(e_o)
    order = np.argsort(cost)[:n_seeds]
    return [home] + [pool[i] for i in order]


def solve_ik(
    model: PandaModel,
    Ts_base_tool: np.ndarray,
    config: IkConfig | None = None,
    *,
    q_start: np.ndarray | None = None,
    T_base_mesh: np.ndarray | None = None,
    stop_after_failures: int | None = None,
    stop_after_unreachable: int | None = None,
    deadline: float | None = None,
    **overrides,
) -> IkResult:
    """Sequential IK for the pen tip along ``Ts_base_tool``.

    Args:
        model: from :func:`app.robot.load_panda`.
        Ts_base_tool: (T, 7) ``wxyz_xyz`` tool targets in the base frame (m), tool z into the
            surface (see :func:`app.robot.poses_to_tool_targets`).
        config: :class:`IkConfig`; keyword ``overrides`` replace its fields
            (e.g. ``tool_speed=0.05, posture_cost=1e-2, damping=1e-6,
            max_iters_per_waypoint=30, tol_mm=0.05``).
        q_start: (7,) configuration to start the approach from (default: q_home, and q_home
            turned toward the first target; the better converged one is kept).
        T_base_mesh: (7,) wxyz_xyz pose of the object mesh (``Placement.T_base_mesh``) for the
            collision check (needs a model built with an object; skipped when None or when the
            model has no object).
        stop_after_failures: stop tracking once more than this many waypoints are not ok
            (a placement search drops a candidate that cannot win); the waypoints left hold
            the last joints with infinite errors, and no collision check runs.
        stop_after_unreachable: stop the collision check once more than this many waypoints
            are not ok or in collision (default: ``stop_after_failures``); the collisions after
            that are not listed.
        deadline: a ``time.perf_counter()`` value: stop the same way once it has passed (a
            time-boxed search discards such a result).

    Returns:
        :class:`IkResult`.
    """
    config = replace(config or IkConfig(), **overrides) if overrides else (config or IkConfig())
    targets = np.asarray(Ts_base_tool, float)
    if targets.ndim != 2 or targets.shape[1] != 7 or len(targets) < 1:
        raise TsvecInputError(f"Ts_base_tool: expected shape (T, 7), got {targets.shape}")
    if not np.all(np.isfinite(targets)):
        raise TsvecInputError("Ts_base_tool: contains NaN or infinite values")
    targets = targets.copy()
    targets[:, :4] /= np.linalg.norm(targets[:, :4], axis=1, keepdims=True)
    T = len(targets)
    t = time_stamps(targets, config)
    R_t = so3_matrix_from_wxyz(targets[:, :4])
    p_t = targets[:, 4:]

    m = model.model
    cfg = mink.Configuration(m)
    sid = model.tool_site_id
    ori_cost = config.orientation_cost * np.array([1.0, 1.0, 0.0 if config.free_pen_roll else 1.0])
    frame_task = mink.FrameTask(
        model.tool_site,
        "site",
        position_cost=config.position_cost,
        orientation_cost=ori_cost,
        lm_damping=config.lm_damping,
    )
    posture = mink.PostureTask(m, cost=config.posture_cost)
    tasks = [frame_task, posture]
    cfg_limit = mink.ConfigurationLimit(m)
    vel_limit = mink.VelocityLimit(m, dict(zip(model.joint_names, model.v_max, strict=True)))
    limits_track = [cfg_limit, vel_limit] if config.velocity_limit else [cfg_limit]

    def errors_now(k: int) -> tuple[float, float]:
        R = cfg.data.site_xmat[sid].reshape(3, 3)
        return _tool_errors(R, cfg.data.site_xpos[sid], R_t[k], p_t[k], config.free_pen_roll)

    def converge(k: int, iters: int, dt: float, limits) -> tuple[int, float, float]:
        e_p, e_o = errors_now(k)
        n = 0
        while n < iters and (e_p > config.tol_mm or e_o > config.tol_deg):
            try:
                v = mink.solve_ik(
                    cfg, tasks, dt, config.solver, damping=config.damping, limits=limits
                )
            except mink.NoSolutionFound:
                break
            cfg.integrate_inplace(v, dt)
            n += 1
            e_p, e_o = errors_now(k)
        return n, e_p, e_o

    t0 = time.perf_counter()
    q = np.zeros((T, len(model.joint_names)))
    e_pos = np.zeros(T)
    e_ori = np.zeros(T)
    iters = np.zeros(T, dtype=int)
    frame_task.set_target(mink.SE3(targets[0]))
    best = None
    if q_start is not None:
        seeds = [np.asarray(q_start, float)]
    else:
        seeds = _first_seeds(model, R_t[0], p_t[0], config.n_seeds, config.free_pen_roll)
    # The approach is free (no velocity limit, posture toward q_home); among the seeds that
    # converge, keep the one farthest from the joint limits (normalised by the joint ranges).
    posture.set_target(model.q_home)
    span = model.q_upper - model.q_lower
    for seed in seeds:
        cfg.update(np.clip(seed, model.q_lower, model.q_upper))
        n, ep, eo = converge(0, config.max_iters_first, 1.0, [cfg_limit])
        margin = float(np.min(np.minimum(cfg.q - model.q_lower, model.q_upper - cfg.q) / span))
        score = (ep > config.tol_mm or eo > config.tol_deg, -margin, ep + eo)
        if best is None or score < best[0]:
            best = (score, cfg.q.copy(), n, ep, eo)
    _, q[0], iters[0], e_pos[0], e_ori[0] = best
    cfg.update(q[0])
    # Along the path the posture task holds the redundancy near the first solution (smooth,
    # same elbow branch) unless told to pull toward q_home.
    posture.set_target(q[0] if config.posture_target == "first" else model.q_home)
    n_bad = int(e_pos[0] > config.reach_tol_mm or e_ori[0] > config.reach_tol_deg)
    stopped = False
    for k in range(1, T):
        over = deadline is not None and time.perf_counter() > deadline
        if over or (stop_after_failures is not None and n_bad > stop_after_failures):
            q[k:], e_pos[k:], e_ori[k:] = q[k - 1], np.inf, np.inf
            stopped = True
            break
        frame_task.set_target(mink.SE3(targets[k]))
        dt = float(t[k] - t[k - 1])
        iters[k], e_pos[k], e_ori[k] = converge(k, config.max_iters_per_waypoint, dt, limits_track)
        q[k] = cfg.q
        if e_pos[k] > config.reach_tol_mm or e_ori[k] > config.reach_tol_deg:
            n_bad += 1
    solve_time = time.perf_counter() - t0

    margins = np.min(np.minimum(q - model.q_lower, model.q_upper - q), axis=1)
    tips = np.zeros((T, 3))
    for k in range(T):
        model.forward(q[k])
        tips[k] = model.data.site_xpos[sid]
    if T > 1:
        ratio = np.abs(np.diff(q, axis=0)) / (np.diff(t)[:, None] * model.v_max[None])
        max_ratio = float(ratio.max())
    else:
        max_ratio = 0.0
    collisions: list[tuple[int, str, str, float]] = []
    ok = (e_pos <= config.reach_tol_mm) & (e_ori <= config.reach_tol_deg) & (margins >= -1e-9)
    if config.check_collisions and not stopped:
        limit = stop_after_failures if stop_after_unreachable is None else stop_after_unreachable
        collisions, complete = _collisions(
            model, q, T_base_mesh, config.collision_depth_m, stop_after=limit, bad=~ok,
            deadline=deadline,
        )  # fmt: skip
        stopped = not complete
    return IkResult(
        joint_names=model.joint_names,
        t=t,
        q=q,
        position_error_mm=e_pos,
        orientation_error_deg=e_ori,
        joint_limit_margin=float(margins.min()),
        joint_limit_margin_per_waypoint=margins,
        collisions=collisions,
        waypoint_ok=ok,
        reachable=bool(ok.all() and not collisions),
        tip_positions=tips,
        targets=targets,
        iterations=iters,
        max_velocity_ratio=max_ratio,
        solve_time_s=solve_time,
        config=config,
        stopped=stopped,
    )


def _geom_label(m: mujoco.MjModel, gid: int) -> str:
    """A readable geom name: its own, else ``body/mesh`` (menagerie collision geoms are unnamed)."""
    name = m.geom(gid).name
    if name:
        return name
    body = m.body(m.geom_bodyid[gid]).name
    mid = m.geom_dataid[gid]
    return f"{body}/{m.mesh(mid).name}" if mid >= 0 else f"{body}/geom{gid}"


def find_collisions(
    model: PandaModel,
    q: np.ndarray,
    T_base_mesh: np.ndarray | None,
    depth_m: float = 5e-4,
    *,
    stop_after: int | None = None,
    bad: np.ndarray | None = None,
) -> list[tuple[int, str, str, float]]:
    """Robot penetrations of the object and of the table plane along ``q`` (T, 7).

    The pen tip never counts. MuJoCo collides the robot's collision meshes with the object's
    convex hull. For a convex object that is exact; otherwise each hull contact is confirmed by
    testing points sampled on the robot geom against the exact (watertight) object mesh, and
    dropped when none is inside. ``stop_after``: stop once more than this many waypoints are
    bad, i.e. marked in ``bad`` (T,) or in collision.

    Returns:
        ``[(waypoint, robot_geom, "object" | "table", depth_m), ...]``, one per pair and waypoint.
    """
    return _collisions(model, q, T_base_mesh, depth_m, stop_after=stop_after, bad=bad)[0]


def _collisions(
    model: PandaModel,
    q: np.ndarray,
    T_base_mesh: np.ndarray | None,
    depth_m: float = 5e-4,
    *,
    stop_after: int | None = None,
    bad: np.ndarray | None = None,
    deadline: float | None = None,
) -> tuple[list[tuple[int, str, str, float]], bool]:
    """:func:`find_collisions`, also stopped at ``deadline`` (a ``time.perf_counter()``).

    The stops serve the placement search: it drops a candidate that cannot win, and the exact
    check of a non-convex object is the slow part.

    Returns:
        ``([(waypoint, robot_geom, "object" | "table", depth_m), ...], complete)``: one entry
        per pair and waypoint; ``complete`` is False when it stopped early.
    """
    m, d = model.model, model.data
    others = {}
    if T_base_mesh is not None and model.has_object:
        model.set_object_pose(np.asarray(T_base_mesh, float))
        others[m.geom(OBJECT_GEOM).id] = "object"
        R_bo = so3_matrix_from_wxyz(np.asarray(T_base_mesh[:4], float))
        t_bo = np.asarray(T_base_mesh[4:], float)
    if model.table_z is not None:
        others[m.geom(TABLE_GEOM).id] = "table"
    if not others:
        return [], True
    exact = model.has_object and not model.object_convex
    pts = dict(collision_points(model)) if exact else {}
    out = []
    n_bad = 0 if bad is None else int(np.count_nonzero(bad))
    for k in range(len(q)):
        if (stop_after is not None and n_bad > stop_after) or (
            deadline is not None and time.perf_counter() > deadline
        ):
            return out, False
        model.forward(q[k])
        mujoco.mj_collision(m, d)
        hits: dict[tuple[int, str], float] = {}
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if c.dist > -depth_m or not (g1 in others or g2 in others):
                continue
            what, robot = (others[g1], g2) if g1 in others else (others[g2], g1)
            hits[(robot, what)] = max(hits.get((robot, what), 0.0), -float(c.dist))
        for (gid, what), depth in hits.items():
            if what == "object" and exact and gid in pts:
                bid = m.geom_bodyid[gid]
                Rb = d.xmat[bid].reshape(3, 3)
                p_obj = (pts[gid] @ Rb.T + d.xpos[bid] - t_bo) @ R_bo
                if not model.object_mesh.contains(p_obj).any():
                    continue
            if not (out and out[-1][0] == k) and not (bad is not None and bad[k]):
                n_bad += 1
            out.append((k, _geom_label(m, gid), what, depth))
    return out, True


def ik_config_fields() -> list[str]:
    """Names of the :class:`IkConfig` fields (accepted as keyword overrides)."""
    return [f.name for f in fields(IkConfig)]
