"""Robot replay: the Franka Panda (MuJoCo Menagerie, Apache-2.0) with a pen, object placement,
reachability, sequential IK with mink, and joint-trajectory export. See docs/robot.md.

Typical use::

    from app.robot import load_panda, default_placement, replay_ik, export_joint_json
    model = load_panda(0.10, object_mesh=mesh, object_scale=1.0)
    placement = default_placement(mesh.bounds, 1.0)
    Ts_mesh_waypoint = read_trajectory("plan.json").Ts_mesh_waypoint  # (T, 7) wxyz_xyz, mesh
    result = replay_ik(model, placement, Ts_mesh_waypoint)
    export_joint_json("joints.json", result, placement=placement)
    sug = suggest_placement(model, Ts_mesh_waypoint, placement)  # never a worse placement
    render_replay(result, model, placement, "replay.mp4")   # MP4 (MuJoCo offscreen)
"""

from ._export import (
    JointTrajectory,
    export_joint_csv,
    export_joint_json,
    load_joint_csv,
    load_joint_json,
)
from ._ik import IkConfig, IkResult, find_collisions, solve_ik, time_stamps
from ._model import PandaModel, body_poses, load_panda, robot_visuals
from ._placement import (
    Placement,
    default_placement,
    parse_placement,
    placement_at,
    poses_to_tool_targets,
    unit_scale,
)
from ._reach import (
    PlacementSuggestion,
    ReachReport,
    check_reachability,
    is_better,
    placement_measure,
    replay_ik,
    report_from_result,
    suggest_placement,
)
from ._trajectory import PoseTrajectory, read_trajectory
from ._video import VideoInfo, VideoUnavailable, check_video_backend, render_replay
from .cli_ik import ik_main

__all__ = [
    "IkConfig",
    "IkResult",
    "JointTrajectory",
    "PandaModel",
    "Placement",
    "PlacementSuggestion",
    "PoseTrajectory",
    "ReachReport",
    "VideoInfo",
    "VideoUnavailable",
    "body_poses",
    "check_reachability",
    "check_video_backend",
    "default_placement",
    "export_joint_csv",
    "export_joint_json",
    "find_collisions",
    "ik_main",
    "is_better",
    "load_joint_csv",
    "load_joint_json",
    "load_panda",
    "parse_placement",
    "placement_at",
    "placement_measure",
    "poses_to_tool_targets",
    "read_trajectory",
    "render_replay",
    "replay_ik",
    "report_from_result",
    "robot_visuals",
    "solve_ik",
    "suggest_placement",
    "time_stamps",
    "unit_scale",
]
