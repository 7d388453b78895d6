"""The Robot tab's three jobs, as computations without GUI: Solve IK (with the automatic
placement search), Check reachability, Suggest placement.

They run on the tab's :class:`app.studio.worker.Worker` thread (mujoco/mink, never JAX, so the
robot never waits behind a plan); :mod:`app.robot.studio_tab` shows what they return. The
thread owns one :class:`JobModels`, the IK's model with the object, separate from the drawing's.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tsvec_core import TsvecInputError

from ._export import export_joint_csv, export_joint_json
from ._ik import IkConfig, IkResult
from ._model import JOINT_NAMES, PandaModel, body_poses, load_panda, robot_visuals
from ._placement import Placement
from ._reach import (
    PlacementSuggestion,
    ReachReport,
    check_reachability,
    replay_ik,
    report_from_result,
    suggest_placement,
)
from ._tab_object import RobotObject


@dataclasses.dataclass(frozen=True)
class JobInputs:
    """What a job needs, read from the GUI when the button is pressed (not later).

    Attributes:
        obj: the scene in the mesh frame; run: the selected run.
        Ts_mesh_waypoint: (T, 7) wxyz_xyz, the run's best trajectory in the mesh frame.
        placement: the object's placement; pen: pen length (m); speed: tool speed (m/s).
    """

    obj: RobotObject
    run: Any
    Ts_mesh_waypoint: np.ndarray
    placement: Placement
    pen: float
    speed: float

    @property
    def report_key(self) -> tuple:
        """What a reachability report depends on (scene, run, placement, pen, speed)."""
        pl = self.placement
        return (
            self.obj.key,
            id(self.run),
            pl.scale,
            tuple(np.round(pl.T_base_mesh, 9)),
            self.pen,
            self.speed,
        )


@dataclasses.dataclass(frozen=True)
class Replay:
    """A solved IK replay, ready to animate and export.

    Attributes:
        result: the IK; placement: where it was solved.
        Ts_mesh_waypoint: (T, 7) wxyz_xyz, the replayed trajectory (mesh frame).
        body_names: the drawn bodies; body_wxyz (T, B, 4), body_xyz (T, B, 3): their poses
            in the base frame at every waypoint (forward kinematics, computed once).
    """

    result: IkResult
    placement: Placement
    Ts_mesh_waypoint: np.ndarray
    pen_length: float
    tool_speed: float
    body_names: tuple[str, ...]
    body_wxyz: np.ndarray
    body_xyz: np.ndarray
    run_label: str
    run_id: int
    scene_name: str
    object_key: tuple


@dataclasses.dataclass(frozen=True)
class SolveOutcome:
    """What Solve IK found: the replay, its report, and the automatic search (if it ran)."""

    replay: Replay
    report: ReachReport
    suggestion: PlacementSuggestion | None


class JobModels:
    """The job thread's model with the object, rebuilt when scene, scale or pen change."""

    def __init__(self) -> None:
        self._model: PandaModel | None = None
        self._key: tuple | None = None

    def get(self, obj: RobotObject, scale: float, pen: float) -> PandaModel:
        key = (obj.key, scale, pen)
        if self._model is None or self._key != key:
            self._model = load_panda(pen, object_mesh=obj.mesh, object_scale=scale)
            self._key = key
        return self._model


def _replay_of(model: PandaModel, res: IkResult, pl: Placement, inp: JobInputs) -> Replay:
    names = tuple(n for n, _ in robot_visuals(model))
    T, B = len(res.q), len(names)
    wxyz, xyz = np.zeros((T, B, 4)), np.zeros((T, B, 3))
    for k in range(T):
        bp = body_poses(model, res.q[k])
        for i, n in enumerate(names):
            wxyz[k, i], xyz[k, i] = bp[n]
    return Replay(
        result=res,
        placement=pl,
        Ts_mesh_waypoint=inp.Ts_mesh_waypoint,
        pen_length=inp.pen,
        tool_speed=inp.speed,
        body_names=names,
        body_wxyz=wxyz,
        body_xyz=xyz,
        run_label=str(getattr(inp.run, "label", "")),
        run_id=int(getattr(inp.run, "run_id", 0)),
        scene_name=inp.obj.name,
        object_key=inp.obj.key,
    )


def solve(models: JobModels, inp: JobInputs, *, auto: bool, budget_s: float) -> SolveOutcome:
    """The IK replay at ``inp.placement``; with ``auto`` and unreachable waypoints, the
    placement search runs first (``budget_s``) and a better placement it finds is replayed
    (a worse one never)."""
    model = models.get(inp.obj, inp.placement.scale, inp.pen)
    pl, cfg = inp.placement, IkConfig(tool_speed=inp.speed)
    res = replay_ik(model, pl, inp.Ts_mesh_waypoint, cfg)
    sug = None
    if not res.reachable and auto:
        sug = suggest_placement(
            model,
            inp.Ts_mesh_waypoint,
            pl,
            cfg,
            time_budget_s=budget_s,
            start_report=report_from_result(res, pl),
        )
        if sug.improved:
            pl, res = sug.placement, sug.report.result
    return SolveOutcome(_replay_of(model, res, pl, inp), report_from_result(res, pl), sug)


def check(models: JobModels, inp: JobInputs) -> ReachReport:
    """The reachability report at ``inp.placement`` (real IK on every waypoint)."""
    model = models.get(inp.obj, inp.placement.scale, inp.pen)
    return check_reachability(model, inp.placement, inp.Ts_mesh_waypoint, tool_speed=inp.speed)


def suggest(
    models: JobModels, inp: JobInputs, *, budget_s: float, start_report: ReachReport | None
) -> PlacementSuggestion:
    """A placement search from ``inp.placement`` (``start_report``: a report at exactly that
    placement and these settings, reused as the search's start)."""
    model = models.get(inp.obj, inp.placement.scale, inp.pen)
    return suggest_placement(
        model,
        inp.Ts_mesh_waypoint,
        inp.placement,
        IkConfig(tool_speed=inp.speed),
        time_budget_s=budget_s,
        start_report=start_report,
    )


JOINT_FORMATS = ("json", "csv")


def joint_file(rep: Replay, fmt: str = "json") -> tuple[str, bytes]:
    """``(file name, bytes)`` of a replay's joint trajectory (``json`` | ``csv``, the
    :mod:`app.robot._export` formats)."""
    if fmt not in JOINT_FORMATS:
        raise TsvecInputError(f"joint file format '{fmt}' is not one of json, csv")
    name = f"{rep.scene_name}_run{rep.run_id}_joints.{fmt}"
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        if fmt == "json":
            export_joint_json(
                path,
                rep.result,
                JOINT_NAMES,
                placement=rep.placement,
                pen_length=rep.pen_length,
                source=f"studio {rep.scene_name} {rep.run_label}",
            )
        else:
            export_joint_csv(path, rep.result, JOINT_NAMES)
        return name, path.read_bytes()
