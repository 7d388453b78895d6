"""Every ``tsvec plan`` / ``tsvec bench`` option that names a planner setting reaches the
config that the run records (issue 10: ``--kernel`` was parsed and then ignored)."""

import argparse
import dataclasses
from types import SimpleNamespace

import pytest

from app import bench, cli, defaults
from tsvec_core import PlanConfig

# Options of `tsvec plan` that are not PlanConfig settings (the scene, the problem, files); the
# problem's settings (cli.PLAN_PROBLEM_OPTIONS) have their own tests below.
NOT_SETTINGS = {
    "help",
    "scene",
    "mesh",
    "roi",
    "data_dir",
    "units",
    "method",
    "preset",
    "steps",
    "sdf_eval",
    "weights",
    "out",
    "all_particles",
    "cache_dir",
    "quiet",
}


def _other_value(action: argparse.Action, current):
    """A valid value for the option that differs from the preset's resolved value."""
    if isinstance(action, argparse.BooleanOptionalAction):
        return not current
    if action.choices:
        return next(c for c in action.choices if c != current)
    if action.type is int:
        return int(current or 0) + 3
    if action.type is float:
        return round(float(current or 0.5) * 0.7 + 0.01, 6)
    raise AssertionError(f"no test value for {action.dest}")


def _argv(action: argparse.Action, value) -> list[str]:
    if isinstance(action, argparse.BooleanOptionalAction):
        return [action.option_strings[0] if value else action.option_strings[1]]
    return [action.option_strings[0], str(value)]


def _plan_actions():
    return [a for a in cli.plan_parser()._actions if a.dest not in NOT_SETTINGS]


def test_every_plan_option_is_mapped_to_a_setting():
    fields = {f.name for f in dataclasses.fields(PlanConfig)}
    dests = {a.dest for a in _plan_actions()}
    assert dests == set(cli.PLAN_SETTING_OPTIONS), dests ^ set(cli.PLAN_SETTING_OPTIONS)
    assert set(cli.PLAN_SETTING_OPTIONS.values()) <= fields


@pytest.mark.parametrize("dest", sorted(cli.PLAN_SETTING_OPTIONS))
@pytest.mark.parametrize("preset", defaults.PRESETS)
def test_plan_option_arrives_in_the_recorded_config(dest, preset):
    action = next(a for a in _plan_actions() if a.dest == dest)
    field = cli.PLAN_SETTING_OPTIONS[dest]
    before = defaults.plan_config("tsvec", preset).validated()
    value = _other_value(action, getattr(before, field))
    args = cli.plan_parser().parse_args(
        ["--scene", "pot", "--preset", preset, *_argv(action, value)]
    )
    cfg = defaults.plan_config(args.method, args.preset, **cli.plan_overrides(args)).validated()
    recorded = cfg.to_dict()  # what make_trajectory writes into the file's "config"
    assert recorded[field] == pytest.approx(value), (dest, value, recorded[field])


def test_plan_kernel_option_reaches_the_stein_parameters():
    """The regression of issue 10 end to end: the option, the config and the optimiser."""
    from tsvec_core import method_spec

    for kernel in ("timestep", "trajectory"):
        args = cli.plan_parser().parse_args(["--scene", "pot", "--kernel", kernel])
        cfg = defaults.plan_config(args.method, args.preset, **cli.plan_overrides(args))
        assert method_spec(cfg.method).params(cfg.validated()).kernel == kernel


def test_every_plan_problem_option_is_a_make_problem_keyword():
    import inspect

    from tsvec_core import make_problem

    keywords = set(inspect.signature(make_problem).parameters)
    dests = {a.dest for a in cli.plan_parser()._actions}
    assert set(cli.PLAN_PROBLEM_OPTIONS) <= dests
    assert set(cli.PLAN_PROBLEM_OPTIONS.values()) <= keywords


def test_plan_sdf_eval_default_is_the_apps():
    args = cli.plan_parser().parse_args(["--scene", "pot"])
    assert cli.problem_overrides(args) == {"sdf_eval": defaults.SDF_EVAL}


@pytest.mark.parametrize("sdf_eval", ["grid", "network"])
def test_plan_sdf_eval_reaches_the_problem_and_the_recorded_config(sdf_eval, monkeypatch, tmp_path):
    """``--sdf-eval`` reaches ``scene_problem`` (-> make_problem) and the file's "config"."""
    import numpy as np

    import app.scenes
    from tsvec_core import SDF_EVALS, TsvecInputError

    assert sdf_eval in SDF_EVALS
    seen = {}

    def scene_problem(scene, **kw):
        seen.update(kw)
        raise TsvecInputError("stop here: the test checks the arguments only")

    monkeypatch.setattr(app.scenes, "resolve_scene", lambda *a, **kw: SimpleNamespace())
    monkeypatch.setattr(app.scenes, "scene_problem", scene_problem)
    argv = ["--scene", "pot", "--quiet", "--sdf-eval", sdf_eval]
    assert cli.plan_main(argv) == 2
    assert seen["sdf_eval"] == sdf_eval
    # The file `--out` writes: the PlanConfig and the problem's settings.
    args = cli.plan_parser().parse_args(argv)
    cfg = defaults.plan_config(args.method, args.preset).validated()
    poses = np.tile([1.0, 0, 0, 0, 0, 0, 0], (4, 1))
    result = SimpleNamespace(best_poses=poses, particles=poses[None], method=cfg.method,
                             config=cfg, metrics={"V": 1.0})  # fmt: skip
    scene = SimpleNamespace(offset=np.zeros(3), scale=1.0, units="m", name="pot", sha256="x",
                            poses_to_mesh=lambda X: X)  # fmt: skip
    traj = cli.plan_trajectory(result, scene, args)
    assert traj.config["sdf_eval"] == sdf_eval and traj.config["method"] == cfg.method
    from tsvec_core import load_trajectory, save_trajectory

    back = load_trajectory(save_trajectory(tmp_path / "t.json", traj))
    assert back.config["sdf_eval"] == sdf_eval


def test_bench_sdf_eval_reaches_the_run_record():
    """``tsvec bench --sdf-eval`` (default the app's) reaches the scene's problem and every
    record (``PreparedScene.info``); the smoke run in test_bench.py checks it end to end."""
    from app.bench import PreparedScene

    assert bench.build_parser().parse_args([]).sdf_eval == defaults.SDF_EVAL
    args = bench.build_parser().parse_args(["--sdf-eval", "network"])
    prep = PreparedScene(name="pot", scene=SimpleNamespace(n_points=3, n_eig=2), sdf=None,
                         steps=5, prep_s=0.0, sdf_mean_abs=0.0, sdf_eval=args.sdf_eval)  # fmt: skip
    assert prep.info()["sdf_eval"] == "network"


BENCH_SETTINGS = {
    "particles": "n_particles",
    "iters": "iters",
    "kernel": "kernel",
    "time_limit": "time_limit",
}


def test_every_bench_setting_option_is_covered():
    p = bench.build_parser()
    args = p.parse_args([])
    assert set(bench.bench_overrides(args)) == set(BENCH_SETTINGS.values())


@pytest.mark.parametrize("method", ["tsvec", "tsvec-paper", "se", "batch-gn", "gn"])
@pytest.mark.parametrize("dest", sorted(BENCH_SETTINGS))
def test_bench_option_arrives_in_the_run_config(method, dest):
    field = BENCH_SETTINGS[dest]
    value = {"particles": 5, "iters": 17, "kernel": "timestep", "time_limit": 42.5}[dest]
    if method == "tsvec-paper" and dest == "kernel":
        value = "trajectory"  # differs from the paper variant's own kernel
    args = bench.build_parser().parse_args([f"--{dest.replace('_', '-')}", str(value)])
    cfg = bench.run_config(bench.PROFILES["quick"], method, "bunny", 0, bench.bench_overrides(args))
    recorded = cfg.validated().to_dict()  # the run record's "config"
    if field == "n_particles" and method == "gn":
        value = 1  # single-trajectory methods: always one particle
    if field == "kernel" and method in ("batch-gn", "gn"):
        return  # no kernel in these methods
    assert recorded[field] == value, (method, dest, recorded[field])


def test_bench_paper_variant_entry_is_the_paper_update():
    cfg = bench.run_config(bench.PROFILES["quick"], "tsvec-paper", "bunny", 0, {}).validated()
    assert cfg.method == "tsvec" and cfg.variant == "paper" and cfg.kernel == "timestep"
    cfg = bench.run_config(bench.PROFILES["quick"], "tsvec", "bunny", 0, {}).validated()
    assert cfg.variant == "robust" and cfg.kernel == "trajectory"
