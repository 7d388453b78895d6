"""The Franka Panda model (MuJoCo Menagerie MJCF) with a pen tool and an optional object geom.

Frames: the MuJoCo world frame is the robot **base** frame (``link0``, z up). The pen is a rigid
body on the flange (the menagerie ``attachment`` frame, 0.107 m past joint 7); the **tool frame**
is the site ``pen_tip`` at the pen tip, with the flange's orientation, so its z-axis runs along
the pen from the flange to the tip.

The object (the planner's mesh, scaled to metres) is an optional static mocap body ``object``
whose pose is the placement's ``T_base_mesh``. Its collision geom is the **convex hull** of the
mesh (MuJoCo collides meshes as hulls); :mod:`app.robot._ik` confirms hull contacts against the
exact mesh when the object is not convex.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from tsvec_core import TsvecInputError, so3_matrix_from_wxyz

ASSET_DIR = Path(__file__).resolve().parents[1] / "assets" / "franka_emika_panda"
PANDA_XML = ASSET_DIR / "panda_nohand.xml"

JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
# Franka datasheet joint velocity limits (rad/s); the MJCF has none.
JOINT_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])

TOOL_SITE = "pen_tip"
FLANGE_SITE = "attachment_site"
PEN_RADIUS = 0.006  # m, pen shaft
PEN_TIP_LENGTH = 0.012  # m, the last part of the pen: a thin tip that may touch the object
PEN_TIP_RADIUS = 0.0015
OBJECT_BODY = "object"
OBJECT_GEOM = "object"
TABLE_GEOM = "table"
PEN_GEOMS = ("pen_shaft", "pen_tip")


@dataclass(eq=False)
class PandaModel:
    """A compiled Panda + pen (+ object) model.

    Attributes:
        model, data: MuJoCo model/data. ``data`` is scratch space: functions here overwrite it.
        joint_names: the 7 arm joints, in ``qpos`` order.
        q_lower, q_upper: (7,) joint position limits (rad).
        v_max: (7,) joint velocity limits (rad/s).
        q_home: (7,) the menagerie ``home`` keyframe.
        pen_length: flange → tip distance (m).
        tool_site, flange_site: site names of the pen tip (tool frame) and the flange.
        object_mesh: the object mesh in metres, in the object frame (mesh frame × scale), or None.
        object_scale: mesh units → metres factor the object geom was built with (1.0 if none).
        object_convex: whether the object is (numerically) convex, i.e. equal to its hull.
        table_z: height of the table plane (collision geom ``table``), or None.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    joint_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    q_home: np.ndarray
    pen_length: float
    tool_site: str = TOOL_SITE
    flange_site: str = FLANGE_SITE
    object_mesh: trimesh.Trimesh | None = None
    object_scale: float = 1.0
    object_convex: bool = True
    table_z: float | None = 0.0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def has_object(self) -> bool:
        return self.object_mesh is not None

    @property
    def tool_site_id(self) -> int:
        return self.model.site(self.tool_site).id

    def set_object_pose(self, T_base_mesh: np.ndarray) -> None:
        """Put the object at ``T_base_mesh`` (wxyz_xyz, (7,)) in ``data`` (mocap pose)."""
        if not self.has_object:
            return
        mid = self.model.body_mocapid[self.model.body(OBJECT_BODY).id]
        self.data.mocap_quat[mid] = np.asarray(T_base_mesh[:4], float)
        self.data.mocap_pos[mid] = np.asarray(T_base_mesh[4:], float)

    def forward(self, q: np.ndarray) -> None:
        """Set ``data.qpos = q`` and run MuJoCo kinematics (body/geom/site poses)."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool (pen tip) pose in the base frame for joints ``q`` (7,): (R (3,3), p (3,))."""
        self.forward(q)
        sid = self.tool_site_id
        return self.data.site_xmat[sid].reshape(3, 3).copy(), self.data.site_xpos[sid].copy()

    def with_object(self, mesh: trimesh.Trimesh | None, scale: float) -> PandaModel:
        """This model rebuilt with ``mesh`` (mesh units, scaled by ``scale`` to metres).

        Returns ``self`` when the same mesh and scale are already loaded.
        """
        if mesh is self._cache.get("object_src") and scale == self.object_scale:
            return self
        return load_panda(
            self.pen_length, object_mesh=mesh, object_scale=scale, table_z=self.table_z
        )


def _add_pen(spec: mujoco.MjSpec, pen_length: float) -> None:
    flange = spec.body("attachment")
    pen = flange.add_body(name="pen")
    shaft_len = pen_length - PEN_TIP_LENGTH
    grey = [0.15, 0.15, 0.2, 1.0]
    # Cylinders are centred on their pos with half-length size[1], along their local z.
    pen.add_geom(
        name="pen_shaft",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[PEN_RADIUS, shaft_len / 2, 0],
        pos=[0, 0, shaft_len / 2],
        rgba=grey,
        group=2,
        contype=1,  # collides with the object only (see load_panda)
        conaffinity=0,
        mass=0.02,
    )
    pen.add_geom(
        name="pen_tip",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[PEN_TIP_RADIUS, PEN_TIP_LENGTH / 2, 0],
        pos=[0, 0, shaft_len + PEN_TIP_LENGTH / 2],
        rgba=[0.05, 0.05, 0.05, 1.0],
        group=2,
        contype=0,  # the tip touches the surface by design: never a collision
        conaffinity=0,
        mass=0.001,
    )
    pen.add_site(name=TOOL_SITE, pos=[0, 0, pen_length], size=[0.002, 0, 0], group=4)


def _add_object(spec: mujoco.MjSpec, mesh_m: trimesh.Trimesh) -> None:
    hull = mesh_m.convex_hull
    spec.add_mesh(
        name="object_hull",
        uservert=np.asarray(hull.vertices, np.float32).ravel().tolist(),
        userface=np.asarray(hull.faces, np.int32).ravel().tolist(),
    )
    body = spec.worldbody.add_body(name=OBJECT_BODY, mocap=True)
    body.add_geom(
        name=OBJECT_GEOM,
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="object_hull",
        rgba=[0.8, 0.5, 0.3, 0.5],
        group=1,
        contype=2,
        conaffinity=1,
        margin=0.0,
    )


RENDER_MESH_CELL = 0.004  # m: vertex clustering of the arm's visual meshes for offscreen video


def cluster_vertices(
    v: np.ndarray, f: np.ndarray, cell: float, *, return_index: bool = False
) -> tuple[np.ndarray, ...]:
    """A lighter mesh: vertices clustered on a ``cell`` grid (each cluster at the mean of its
    vertices), degenerate and duplicate faces dropped. Returns ``(vertices, faces)``, and with
    ``return_index`` also the index of each kept face in ``f`` (to carry face attributes)."""
    v, f = np.asarray(v, float), np.asarray(f)
    _, inv = np.unique(np.round(v / cell).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv)
    nv = np.zeros((len(cnt), 3))
    np.add.at(nv, inv, v)
    nv /= cnt[:, None]
    nf = inv[f]
    ok = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
    _, keep = np.unique(np.sort(nf[ok], axis=1), axis=0, return_index=True)
    kept = np.flatnonzero(ok)[np.sort(keep)]
    return (nv, nf[kept], kept) if return_index else (nv, nf[kept])


_LIGHT_MESHES: dict[Path, tuple[np.ndarray, np.ndarray] | None] = {}


def _lighter(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The clustered copy of one visual mesh file, or None to keep the original."""
    try:
        tm = trimesh.load(path, force="mesh", process=False)
    except Exception:  # an unreadable copy: keep MuJoCo's own loading of the file
        return None
    v, f = cluster_vertices(tm.vertices, tm.faces, RENDER_MESH_CELL)
    if len(f) < 4 or len(f) > 0.9 * len(tm.faces):
        return None
    if abs(trimesh.Trimesh(v, f, process=False).volume) < 0.5 * abs(tm.volume):
        return None
    return v, f


def _lighter_visual_meshes(spec: mujoco.MjSpec) -> None:
    """Replace the arm's visual meshes (127k triangles) by clustered copies (software OpenGL
    spends half a frame on them); a mesh that would lose its volume keeps the original."""
    visual = {g.meshname for g in spec.geoms if g.contype == 0 and g.meshname}
    for mesh in spec.meshes:
        if mesh.name not in visual or not mesh.file:
            continue
        path = ASSET_DIR / spec.meshdir / mesh.file
        if path not in _LIGHT_MESHES:
            _LIGHT_MESHES[path] = _lighter(path)
        if _LIGHT_MESHES[path] is None:
            continue
        v, f = _LIGHT_MESHES[path]
        mesh.file = ""
        mesh.uservert = v.astype(np.float32).ravel().tolist()
        mesh.userface = f.astype(np.int32).ravel().tolist()


def _add_object_visual(spec: mujoco.MjSpec, mesh_m: trimesh.Trimesh) -> None:
    """The exact object mesh as a visual geom of the object body; its hull geom is hidden."""
    spec.add_mesh(
        name="object_visual",
        uservert=np.asarray(mesh_m.vertices, np.float32).ravel().tolist(),
        userface=np.asarray(mesh_m.faces, np.int32).ravel().tolist(),
    )
    spec.geom(OBJECT_GEOM).group = 3  # not drawn (MuJoCo draws groups 0-2 by default)
    spec.body(OBJECT_BODY).add_geom(
        name="object_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="object_visual",
        rgba=[0.86, 0.86, 0.9, 1.0],
        group=1,
        contype=0,
        conaffinity=0,
    )


def _add_table(spec: mujoco.MjSpec, table_z: float) -> None:
    spec.worldbody.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.0, 1.0, 0.01],
        pos=[0, 0, table_z],
        rgba=[0.6, 0.6, 0.6, 0.3],
        group=1,
        contype=2,  # like the object: collides with the robot, not with the object
        conaffinity=1,
    )


def load_panda(
    pen_length: float = 0.10,
    *,
    object_mesh: trimesh.Trimesh | None = None,
    object_scale: float = 1.0,
    table_z: float | None = 0.0,
    for_rendering: bool = False,
) -> PandaModel:
    """Load the menagerie Panda (no gripper) with a pen of ``pen_length`` m on the flange.

    Args:
        pen_length: flange → pen tip distance in metres, in (0.02, 0.5].
        object_mesh: optional object mesh in its own (mesh) units and frame; added as a static
            mocap body for collision checks (place it with :meth:`PandaModel.set_object_pose`).
        object_scale: mesh units → metres (e.g. 1e-3 for a mesh in mm).
        table_z: height (m, base frame) of the table plane the robot is mounted on; robot geoms
            below it count as collisions (``link0`` stands on it). None: no table.
        for_rendering: for offscreen pictures (:mod:`app.robot._video`): the object is drawn
            with its exact mesh (a visual geom; its collision hull is hidden), the table is
            opaque and a light is added. Collisions are the same.
    """
    if not (0.02 < float(pen_length) <= 0.5):
        raise TsvecInputError(f"pen_length: must be in (0.02, 0.5] m, got {pen_length}")
    if not (np.isfinite(object_scale) and object_scale > 0):
        raise TsvecInputError(f"object_scale: must be a positive number, got {object_scale}")
    spec = mujoco.MjSpec.from_file(str(PANDA_XML))
    # Only robot-vs-object contacts matter here (self-collision is not checked): robot geoms keep
    # contype 1 but get conaffinity 0, the object has contype 2 / conaffinity 1, so MuJoCo's
    # filter (c1 & a2) | (c2 & a1) passes robot-object pairs only.
    for g in spec.geoms:
        if g.contype != 0:
            g.conaffinity = 0
    _add_pen(spec, float(pen_length))
    mesh_m = None
    convex = True
    if object_mesh is not None:
        if len(object_mesh.faces) == 0:
            raise TsvecInputError("object_mesh: has no faces")
        mesh_m = trimesh.Trimesh(
            np.asarray(object_mesh.vertices, float) * object_scale,
            np.asarray(object_mesh.faces),
            process=False,
        )
        _add_object(spec, mesh_m)
        if for_rendering:
            _add_object_visual(spec, mesh_m)
        hull_vol = mesh_m.convex_hull.volume
        convex = bool(mesh_m.is_watertight and abs(mesh_m.volume) >= 0.995 * hull_vol)
    if table_z is not None:
        _add_table(spec, float(table_z))
        if for_rendering:
            spec.add_texture(
                name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.82, 0.8, 0.76],
                rgb2=[0.74, 0.72, 0.68], width=300, height=300,
            )  # fmt: skip
            spec.add_material(name="grid", textures=["", "grid"], texrepeat=[8, 8])
            g = spec.geom(TABLE_GEOM)
            g.material, g.rgba = "grid", [1.0, 1.0, 1.0, 1.0]
    if for_rendering:
        _lighter_visual_meshes(spec)
        spec.add_texture(
            name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.93, 0.95, 0.98],
            rgb2=[0.55, 0.62, 0.72], width=256, height=256,
        )  # fmt: skip
        spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
        spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
        spec.visual.quality.offsamples = 0  # no multisampling: software GL draws 2x faster
        for pos, d in (([0.5, -0.5, 2.5], [-0.2, 0.2, -1.0]), ([-1.0, 1.0, 2.0], [0.5, -0.5, -1])):
            spec.worldbody.add_light(
                pos=pos, dir=d, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False
            )
    model = spec.compile()
    data = mujoco.MjData(model)
    jids = [model.joint(n).id for n in JOINT_NAMES]
    q_home = np.array(model.key("home").qpos[: len(JOINT_NAMES)], float)
    pm = PandaModel(
        model=model,
        data=data,
        joint_names=JOINT_NAMES,
        q_lower=model.jnt_range[jids, 0].copy(),
        q_upper=model.jnt_range[jids, 1].copy(),
        v_max=JOINT_VELOCITY_LIMITS.copy(),
        q_home=q_home,
        pen_length=float(pen_length),
        object_mesh=mesh_m,
        object_scale=float(object_scale),
        object_convex=convex,
        table_z=None if table_z is None else float(table_z),
    )
    pm._cache["object_src"] = object_mesh
    pm.forward(q_home)
    return pm


# ------------------------------------------------------------------------------------------
# Geometry for drawing (viser) and for point-based collision checks


def _geom_trimesh(model: mujoco.MjModel, gid: int) -> trimesh.Trimesh | None:
    """Geom ``gid`` as a trimesh in its **body** frame (None for unsupported types)."""
    gtype = model.geom_type[gid]
    size = model.geom_size[gid]
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mid = model.geom_dataid[gid]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        mesh = trimesh.Trimesh(
            model.mesh_vert[v0 : v0 + nv].astype(float),
            model.mesh_face[f0 : f0 + nf].astype(np.int64),
            process=False,
        )
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size[:3])
    else:
        return None
    T = np.eye(4)
    T[:3, :3] = so3_matrix_from_wxyz(model.geom_quat[gid])
    T[:3, 3] = model.geom_pos[gid]
    mesh.apply_transform(T)
    return mesh


def _geom_rgba(model: mujoco.MjModel, gid: int) -> np.ndarray:
    matid = model.geom_matid[gid]
    return model.mat_rgba[matid] if matid >= 0 else model.geom_rgba[gid]


def robot_visuals(model: PandaModel) -> list[tuple[str, trimesh.Trimesh]]:
    """The robot's visual geometry, one coloured trimesh per body, in that body's frame.

    Returns ``[(body_name, mesh), ...]`` for ``link0..link7`` and ``pen`` (not the object).
    Each mesh carries per-face colours (RGBA uint8) from the MJCF materials; place it in the base
    frame with :func:`body_poses`. Visual geoms are those in groups 0–2 that do not collide
    (the menagerie visual class) plus the pen.
    """
    if "visuals" in model._cache:
        return model._cache["visuals"]
    m = model.model
    per_body: dict[str, list[trimesh.Trimesh]] = {}
    for gid in range(m.ngeom):
        body = m.body(m.geom_bodyid[gid]).name
        if body in ("world", OBJECT_BODY):
            continue
        is_pen = m.geom(gid).name in PEN_GEOMS
        is_visual = m.geom_contype[gid] == 0 and m.geom_conaffinity[gid] == 0
        if not (is_pen or (is_visual and m.geom_group[gid] <= 2)):
            continue
        mesh = _geom_trimesh(m, gid)
        if mesh is None:
            continue
        rgba = np.clip(np.round(_geom_rgba(m, gid) * 255), 0, 255).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(
            mesh, face_colors=np.tile(rgba, (len(mesh.faces), 1))
        )
        per_body.setdefault(body, []).append(mesh)
    out = [(name, trimesh.util.concatenate(ms)) for name, ms in per_body.items()]
    model._cache["visuals"] = out
    return out


def body_poses(model: PandaModel, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World (= base) poses of the bodies of :func:`robot_visuals` for joints ``q`` (7,).

    Returns ``{body_name: (wxyz (4,), xyz (3,))}``.
    """
    q = np.asarray(q, float)
    if q.shape != (len(model.joint_names),):
        raise TsvecInputError(f"q: expected shape ({len(model.joint_names)},), got {q.shape}")
    model.forward(q)
    m, d = model.model, model.data
    out = {}
    for name, _ in robot_visuals(model):
        bid = m.body(name).id
        out[name] = (d.xquat[bid].copy(), d.xpos[bid].copy())
    return out


def collision_points(model: PandaModel, per_geom: int = 400) -> list[tuple[int, np.ndarray]]:
    """Sample points on each robot collision geom (vertices + area-uniform samples), geom frame.

    Returns ``[(geom_id, points (P, 3) in the body frame), ...]``; used to confirm hull contacts
    against a non-convex object mesh.
    """
    if "collision_points" in model._cache:
        return model._cache["collision_points"]
    m = model.model
    rng = np.random.default_rng(0)
    out = []
    for gid in range(m.ngeom):
        body = m.body(m.geom_bodyid[gid]).name
        if body in ("world", OBJECT_BODY) or m.geom_contype[gid] == 0:
            continue
        mesh = _geom_trimesh(m, gid)
        if mesh is None:
            continue
        samples, _ = trimesh.sample.sample_surface(mesh, per_geom, seed=rng.integers(1 << 31))
        out.append((gid, np.vstack([mesh.vertices, samples])))
    model._cache["collision_points"] = out
    return out
