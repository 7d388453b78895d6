"""A precomputed reachability map of the Panda's flange, and a cheap placement score from it.

The real measure of a placement is the sequential IK (:func:`app.robot.replay_ik`, ~1 ms per
waypoint and up to 30 QP steps on a failing one). A placement search needs thousands of
candidates, so it first ranks them with this map and runs the real IK on a few only.

**The map.** With the pen's roll left free, whether a waypoint can be reached depends on the
flange position ``f = p_tip − L·a`` and the pen axis ``a`` only (joint 7 turns about ``a``).
Joint 1 turns about base z, so the flange poses reachable with ``q1 = φ`` are those reachable
with ``q1 = 0`` turned by ``φ``: a pose is binned in cylindrical coordinates (radius r, height
z) with its axis expressed in the frame turned to the flange's azimuth (radial, tangential,
vertical components; polar and azimuth angle bins). Random configurations (``q1 = 0``, the other
joints uniform at least :data:`JOINT_MARGIN` inside their limits) are put through a vectorised
forward kinematics (the MJCF body chain, equal to MuJoCo's to 1e-15); those with an arm point
closer than its radius to the table are dropped. Each cell keeps its sample count (a dexterity
proxy) and up to :data:`KEEP` configurations.

**The collision proxy.** For a candidate placement, each waypoint's kept configurations are
turned to the waypoint's azimuth (that is joint 1, checked against its limits) and their arm
points (elbow, forearm, wrist, flange; one radius each) are tested against a distance grid of
the object (0 inside, Euclidean distance outside, from a voxelised inside test of the mesh). A
waypoint counts as reachable when some kept configuration reaches it without a point inside the
object. Continuity along the path (one elbow branch, joint speeds) is not modelled: the search
verifies its choice with the real IK.
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage

from tsvec_core import so3_matrix_from_wxyz

from ._model import PandaModel

log = logging.getLogger("tsvec.robot")

# Bins: radius and height (m), pen-axis polar and azimuth angle (in the flange's azimuth frame).
DR = 0.05
DZ = 0.05
R_MAX = 1.0
Z_MIN, Z_MAX = -0.4, 1.4
N_POLAR = 9  # 20° bins
N_AZIM = 18  # 20° bins
N_SAMPLES = 600_000
KEEP = 3
JOINT_MARGIN = 0.1  # rad: mapped configurations keep this far from the joint limits
AZIMUTH_WEIGHT = 0.2  # proxy score per radian of the path's azimuth range (ProxyScore.key)
TABLE_CLEARANCE = 0.06  # m: arm points this close to the table plane z = 0 drop a sample

# Arm points for the collision proxy: (body or "mid:a:b:t", radius m). Body origins of the
# elbow (link3, link4), wrist (link5 = link6 origin, link7), flange, and points along the upper
# arm and the forearm. Radii are those of the menagerie collision meshes, rounded down.
_ARM_POINTS: tuple[tuple[str, float], ...] = (
    ("mid:link2:link3:0.5", 0.06),
    ("link3", 0.065),
    ("link4", 0.065),
    ("mid:link4:link5:0.33", 0.055),
    ("mid:link4:link5:0.67", 0.055),
    ("link5", 0.06),
    ("link7", 0.055),
    ("attachment", 0.04),
)
_CHAIN = ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "attachment")


@dataclass(frozen=True)
class _Chain:
    """The MJCF body chain link0 → flange: per body (R_parent_body, p_parent_body, has_joint)."""

    R: tuple[np.ndarray, ...]
    p: tuple[np.ndarray, ...]
    joint: tuple[bool, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray

    @staticmethod
    def of(model: PandaModel) -> _Chain:
        m = model.model
        Rs, ps, js = [], [], []
        for name in _CHAIN:
            b = m.body(name).id
            Rs.append(so3_matrix_from_wxyz(m.body_quat[b]))
            ps.append(m.body_pos[b].copy())
            has = bool(m.body_jntnum[b])
            if has:
                j = m.body_jntadr[b]
                if not (np.allclose(m.jnt_axis[j], [0, 0, 1]) and np.allclose(m.jnt_pos[j], 0)):
                    raise ValueError(f"{name}: expected a hinge about its body z-axis")
            js.append(has)
        return _Chain(tuple(Rs), tuple(ps), tuple(js), model.q_lower.copy(), model.q_upper.copy())

    def key(self) -> bytes:
        return b"".join(np.asarray(a, np.float64).tobytes() for a in (*self.R, *self.p))

    def fk(self, q: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Vectorised forward kinematics: ``q`` (N, 7) → ({body: origin (N, 3)}, flange z (N, 3)).

        Rotations are kept as their three columns so that each fixed body rotation is a few
        multiply-adds of (N, 3) arrays and each joint a 2-D rotation of two columns.
        """
        N, dt = len(q), q.dtype
        cols = [np.zeros((N, 3), dt) for _ in range(3)]
        for i in range(3):
            cols[i][:, i] = 1.0
        p = np.zeros((N, 3), dt)
        out: dict[str, np.ndarray] = {}
        j = 0
        for name, Rb, pb, has in zip(_CHAIN, self.R, self.p, self.joint, strict=True):
            Rb, pb = Rb.astype(dt), pb.astype(dt)
            for k in range(3):
                if pb[k] != 0.0:
                    p = p + cols[k] * pb[k]
            new = []
            for c in range(3):
                acc = 0.0
                for k in range(3):
                    if abs(Rb[k, c]) > 1e-12:
                        acc = acc + cols[k] * Rb[k, c]
                new.append(acc)
            cols = new
            if has:
                cq, sq = np.cos(q[:, j])[:, None], np.sin(q[:, j])[:, None]
                c0, c1 = cols[0], cols[1]
                cols = [cq * c0 + sq * c1, cq * c1 - sq * c0, cols[2]]
                j += 1
            out[name] = p
        return out, cols[2]

    def arm_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q`` (N, 7) → (arm points (N, P, 3), radii (P,), flange (N, 3), flange z (N, 3))."""
        org, a = self.fk(q)
        pts = []
        for what, _ in _ARM_POINTS:
            if what.startswith("mid:"):
                _, b0, b1, t = what.split(":")
                pts.append((1 - float(t)) * org[b0] + float(t) * org[b1])
            else:
                pts.append(org[what])
        radii = np.array([r for _, r in _ARM_POINTS], q.dtype)
        return np.stack(pts, 1), radii, org["attachment"], a


def _cells(f: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flange positions ``f`` and pen axes ``a`` (…, 3) → (flat cell index, inside, azimuth)."""
    r = np.hypot(f[..., 0], f[..., 1])
    phi = np.arctan2(f[..., 1], f[..., 0])
    c, s = np.cos(phi), np.sin(phi)
    a_rad = c * a[..., 0] + s * a[..., 1]
    a_tan = -s * a[..., 0] + c * a[..., 1]
    ir = np.floor(r / DR).astype(np.int64)
    iz = np.floor((f[..., 2] - Z_MIN) / DZ).astype(np.int64)
    nr, nz = _shape()[:2]
    inside = (ir < nr) & (iz >= 0) & (iz < nz)
    it = np.minimum(
        (np.arccos(np.clip(a[..., 2], -1, 1)) / np.pi * N_POLAR).astype(np.int64), N_POLAR - 1
    )
    ip = ((np.arctan2(a_tan, a_rad) + np.pi) / (2 * np.pi) * N_AZIM).astype(np.int64) % N_AZIM
    ir, iz = np.clip(ir, 0, nr - 1), np.clip(iz, 0, nz - 1)
    flat = ((ir * nz + iz) * N_POLAR + it) * N_AZIM + ip
    return flat, inside, phi


def _shape() -> tuple[int, int, int, int]:
    return (int(round(R_MAX / DR)), int(round((Z_MAX - Z_MIN) / DZ)), N_POLAR, N_AZIM)


@dataclass(frozen=True)
class ReachMap:
    """Flange reachability of the Panda (see the module docstring).

    Attributes:
        counts: (n_cells,) samples per cell.
        kept: (n_cells, KEEP) indices into ``q`` of configurations kept per cell (−1: none).
        q: (M, 7) the kept configurations (``q1 = 0``).
        phi: (M,) their flange azimuths (rad).
        n_samples: configurations sampled.
    """

    counts: np.ndarray
    kept: np.ndarray
    q: np.ndarray
    phi: np.ndarray
    n_samples: int
    chain: _Chain

    def lookup(self, f: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flange positions/axes (…, 3) → (counts (…), kept ids (…, KEEP), azimuth (…))."""
        flat, inside, phi = _cells(f, a)
        cnt = np.where(inside, self.counts[flat], 0)
        kept = np.where(inside[..., None], self.kept[flat], -1)
        return cnt, kept, phi


_MAPS: dict[bytes, ReachMap] = {}
_MAPS_LOCK = threading.Lock()
_FORMAT = 1  # bump when the map's construction changes (the disk cache key includes it)


def _cache_file(key: bytes) -> Path:
    root = Path(os.environ.get("TSVEC_CACHE_DIR") or Path.home() / ".cache" / "tsvec")
    return root / "robot" / f"reachmap-{hashlib.sha1(key).hexdigest()[:16]}.npz"


def reach_map(
    model: PandaModel, n_samples: int = N_SAMPLES, seed: int = 0, *, disk_cache: bool = True
) -> ReachMap:
    """The reachability map of ``model``'s arm: built once (~1 s on 2 cores), then kept in
    memory and in ``$TSVEC_CACHE_DIR`` (default ``~/.cache/tsvec``) ``/robot/``, keyed by the
    arm's kinematics, the bins and the sampling; an unreadable cache file is rebuilt."""
    chain = _Chain.of(model)
    bins = np.array([DR, DZ, R_MAX, Z_MIN, Z_MAX, N_POLAR, N_AZIM, KEEP, JOINT_MARGIN,
                     TABLE_CLEARANCE, n_samples, seed, _FORMAT], float)  # fmt: skip
    key = chain.key() + np.concatenate([chain.q_lower, chain.q_upper, bins]).tobytes()
    with _MAPS_LOCK:
        if key in _MAPS:
            return _MAPS[key]
        path = _cache_file(key) if disk_cache else None
        rm = None
        if path is not None and path.is_file():
            try:
                with np.load(path) as z:
                    rm = ReachMap(z["counts"], z["kept"], z["q"], z["phi"], n_samples, chain)
            except (OSError, KeyError, ValueError) as e:
                log.warning("reachability map cache %s unreadable (%s): rebuilding", path, e)
        if rm is None:
            rm = _build(chain, n_samples, seed)
            if path is not None:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                    np.savez(tmp, counts=rm.counts, kept=rm.kept, q=rm.q, phi=rm.phi)
                    os.replace(tmp, path)
                except OSError as e:
                    log.warning("reachability map not cached in %s: %s", path, e)
        _MAPS[key] = rm
        return rm


def _build(chain: _Chain, n_samples: int, seed: int) -> ReachMap:
    rng = np.random.default_rng(seed)
    lo, hi = chain.q_lower + JOINT_MARGIN, chain.q_upper - JOINT_MARGIN
    q = rng.uniform(lo, hi, size=(n_samples, 7)).astype(np.float32)
    q[:, 0] = 0.0  # joint 1: symmetry about base z (applied per waypoint)
    q[:, 6] = 0.0  # joint 7 turns about the pen axis (free roll): no effect on (f, a)
    pts, radii, f, a = chain.arm_points(q)
    ok = np.all(pts[:, :, 2] > np.maximum(radii, TABLE_CLEARANCE), axis=1)
    q, f, a = q[ok], f[ok], a[ok]
    flat, inside, phi = _cells(f, a)
    q, flat, phi = q[inside], flat[inside], phi[inside]
    n_cells = int(np.prod(_shape()))
    counts = np.bincount(flat, minlength=n_cells).astype(np.int32)
    # The first KEEP samples of each cell (sample order is random, so they are a random pick).
    order = np.argsort(flat, kind="stable")
    fs = flat[order]
    start = np.searchsorted(fs, np.arange(n_cells))
    rank = np.arange(len(fs)) - start[fs]
    sel = rank < KEEP
    kept = np.full((n_cells, KEEP), -1, np.int32)
    ids = np.arange(int(sel.sum()))
    kept[fs[sel], rank[sel]] = ids
    src = order[sel]
    return ReachMap(
        counts, kept, q[src].astype(np.float32), phi[src].astype(np.float32), n_samples, chain
    )


@dataclass(frozen=True)
class ObjectDistance:
    """Distance (m) to the object on a voxel grid in the object frame: 0 inside, > 0 outside.

    Built from an inside test of the grid centres (``trimesh.contains`` for a watertight mesh,
    the convex hull's planes otherwise) and a Euclidean distance transform; points off the grid
    are far (``inf``).
    """

    origin: np.ndarray
    cell: float
    dist: np.ndarray

    @staticmethod
    def of(mesh_m: trimesh.Trimesh, pad: float = 0.1, max_cells: int = 56) -> ObjectDistance:
        lo, hi = mesh_m.bounds[0] - pad, mesh_m.bounds[1] + pad
        cell = float(np.max(hi - lo)) / max_cells
        n = np.maximum(1, np.ceil((hi - lo) / cell).astype(int))
        axes = [lo[i] + cell * (np.arange(n[i]) + 0.5) for i in range(3)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        if mesh_m.is_watertight:
            inside = mesh_m.contains(g)
        else:
            hull = mesh_m.convex_hull
            inside = np.all(g @ hull.face_normals.T - np.sum(
                hull.face_normals * hull.triangles[:, 0], 1) <= 0, axis=1)  # fmt: skip
        inside = inside.reshape(n)
        dist = ndimage.distance_transform_edt(~inside) * cell if inside.any() else None
        if dist is None:
            dist = np.full(n, np.inf)
        return ObjectDistance(lo, cell, dist.astype(np.float32))

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Distances (…) at object-frame points ``p`` (…, 3)."""
        idx = np.floor((p - self.origin) / self.cell).astype(np.int64)
        n = np.array(self.dist.shape)
        ok = np.all((idx >= 0) & (idx < n), axis=-1)
        idx = np.clip(idx, 0, n - 1)
        d = self.dist[idx[..., 0], idx[..., 1], idx[..., 2]]
        # A grid cell's centre stands for the whole cell: subtract half its diagonal.
        return np.where(ok, np.maximum(d - 0.87 * self.cell, 0.0), np.inf)


def object_distance(model: PandaModel) -> ObjectDistance | None:
    """The distance grid of ``model``'s object (cached on the model), or None without one."""
    if not model.has_object:
        return None
    if "object_distance" not in model._cache:
        model._cache["object_distance"] = ObjectDistance.of(model.object_mesh)
    return model._cache["object_distance"]


@dataclass(frozen=True)
class ProxyScore:
    """Map-based scores of candidate placements (C candidates, W waypoints each).

    Attributes:
        reachable: (C,) waypoints whose flange pose lies in a mapped cell.
        ok: (C,) waypoints with a kept configuration that respects joint 1's limits and keeps
            the arm points out of the object (equals ``reachable`` when not checked).
        dexterity: (C,) mean log(1 + samples) over the waypoints (more ways to reach them).
        azimuth_range: (C,) range (rad) of the waypoints' flange azimuths about the base axis.
        n_waypoints: W.
    """

    reachable: np.ndarray
    ok: np.ndarray
    dexterity: np.ndarray
    azimuth_range: np.ndarray
    n_waypoints: int

    def key(self, with_collisions: bool) -> np.ndarray:
        """One number per candidate, higher is better: the fraction of waypoints the map can
        reach, plus AZIMUTH_WEIGHT per radian of azimuth range, plus a dexterity tie-break.

        Why the azimuth range: the map scores waypoints one by one, but the sequential IK
        follows one configuration branch and fails where the path drives it into joint limits.
        A path that turns the pen around a vertical axis (a pot's side) is tracked best when
        joint 1 does the turning, i.e. when the path spans a wide azimuth about the base axis
        (the object close to the robot). On 150 random placements of the pot plan
        (docs/data/pot_tsvec.json) this term put the two best placements by the real IK among
        the proxy's top ten, against none without it (see docs/robot.md).
        """
        n = self.ok if with_collisions else self.reachable
        frac = n / max(1, self.n_waypoints)
        dex = self.dexterity / (1.0 + self.dexterity.max(initial=0.0))
        return frac + AZIMUTH_WEIGHT * self.azimuth_range + 1e-3 * dex


def proxy_scores(
    rm: ReachMap,
    flange: np.ndarray,
    axis: np.ndarray,
    Ts_base_mesh: np.ndarray | None = None,
    dist: ObjectDistance | None = None,
) -> ProxyScore:
    """Score candidates from flange positions/pen axes (C, W, 3) in the base frame.

    With ``Ts_base_mesh`` (C, 7) wxyz_xyz and ``dist``, the kept configurations are also
    checked for joint 1's limits and against the object (see the module docstring).
    """
    cnt, kept, phi = rm.lookup(flange, axis)
    reach = cnt > 0
    dex = np.log1p(cnt).mean(axis=-1)
    n_reach = reach.sum(axis=-1)
    az = np.ptp(np.unwrap(phi, axis=-1), axis=-1)
    W = cnt.shape[-1]
    if Ts_base_mesh is None:
        return ProxyScore(n_reach, n_reach, dex, az, W)
    C = cnt.shape[0]
    ids = kept.reshape(-1)
    has = ids >= 0
    ok_cfg = np.zeros(len(ids), bool)
    if has.any():
        sel = ids[has]
        # Joint 1 = the turn from the configuration's flange azimuth to the waypoint's.
        dphi = np.repeat(phi.reshape(-1), kept.shape[-1])[has] - rm.phi[sel]
        dphi = (dphi + np.pi) % (2 * np.pi) - np.pi
        j1 = (dphi >= rm.chain.q_lower[0]) & (dphi <= rm.chain.q_upper[0])
        good = j1.copy()
        if dist is not None:
            pts, radii, _, _ = rm.chain.arm_points(rm.q[sel].astype(np.float64))
            c, s = np.cos(dphi), np.sin(dphi)
            x = c[:, None] * pts[:, :, 0] - s[:, None] * pts[:, :, 1]
            y = s[:, None] * pts[:, :, 0] + c[:, None] * pts[:, :, 1]
            pb = np.stack([x, y, pts[:, :, 2]], -1)  # (n, P, 3) base frame
            cand = np.repeat(np.arange(C), W * kept.shape[-1])[has]
            T = np.asarray(Ts_base_mesh, float)
            R = so3_matrix_from_wxyz(T[:, :4])[cand]  # (n, 3, 3)
            po = np.matmul(pb - T[cand, None, 4:], R)  # rows: R^T (p - t)
            good &= np.all(dist(po) >= radii[None], axis=1)
        ok_cfg[has] = good
    ok = ok_cfg.reshape(C, W, -1).any(-1)
    return ProxyScore(n_reach, ok.sum(-1), dex, az, W)
