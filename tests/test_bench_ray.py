"""``tsvec bench --ray``: the smoke profile through a local Ray with 2 workers.

The plan is deterministic for a seed, so the Ray path (scene prepared in one task, shipped to
the run tasks through the object store, runs in other processes) must give exactly the
in-process numbers. One local Ray serves the whole module (its start and the workers' JIT
compilation dominate the cost); ``run_on_ray`` reuses an initialised Ray.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys

import pytest

from app import bench, bench_ray

ARGS = ["--profile", "smoke", "--methods", "gn", "tsvec", "--seeds", "2"]
ENERGY = ("V_s", "V_a", "V_f", "V_e", "V", "iterations", "status", "failed")


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'tsvec[cluster]')")
    bench_ray._init_ray(ray, None, 2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def outs(tmp_path_factory, ray_session):
    base = tmp_path_factory.mktemp("bench_ray")
    local, distributed = base / "inproc", base / "ray"
    assert bench.bench_main([*ARGS, "--out", str(local)]) == 0
    assert bench.bench_main([*ARGS, "--out", str(distributed), "--ray", "--ray-workers", "2"]) == 0
    return local, distributed


def _rows(out):
    with open(out / "results.csv") as f:
        return list(csv.DictReader(f))


def test_ray_gives_the_in_process_energies(outs):
    local, distributed = outs
    a, b = _rows(local), _rows(distributed)
    assert [(r["scene"], r["method"], r["seed"]) for r in a] == [
        (r["scene"], r["method"], r["seed"]) for r in b
    ]
    assert len(a) == 6  # 2 scenes x (gn once + tsvec x 2 seeds)
    for ra, rb in zip(a, b, strict=True):
        assert {c: ra[c] for c in ENERGY} == {c: rb[c] for c in ENERGY}, ra["scene"]
    # Same layout: every run's history and trajectory, the scene clouds, tables and plots.
    for sub in ("runs", "histories", "trajectories", "scenes", "plots"):
        assert sorted(p.name for p in (local / sub).iterdir()) == sorted(
            p.name for p in (distributed / sub).iterdir()
        ), sub
    assert "TSVEC" in (distributed / "table.md").read_text()


def test_ray_records_say_which_worker_ran_them(outs):
    _, distributed = outs
    recs = bench.load_records(distributed)
    assert all(r["worker"].endswith(":cpu") for r in recs)
    assert len({r["worker"] for r in recs}) >= 1


def test_resume_reruns_only_failed_runs(outs, capsys):
    """A run recorded as failed is run again by --resume; the finished ones are kept."""
    _, distributed = outs
    runs = distributed / "runs"
    keep = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    victim = runs / "pot__tsvec__s1.json"
    rec = json.loads(victim.read_text())
    energy = {c: rec[c] for c in ("V", "V_s")}
    rec.update(status="failed", failed=True, V=float("nan"), error="lost worker (test)")
    victim.write_text(json.dumps(rec))
    capsys.readouterr()
    rc = bench.bench_main([*ARGS, "--out", str(distributed), "--ray", "--resume"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "resume: 5 runs already in" in err and "[ray] 1 runs on" in err
    again = json.loads(victim.read_text())
    assert again["status"] != "failed" and {c: again[c] for c in energy} == energy
    for name, mtime in keep.items():
        if name != victim.name:
            assert (runs / name).stat().st_mtime_ns == mtime, name


def test_a_run_failing_on_the_worker_is_retried_then_reported(tmp_path, ray_session):
    """The worker raises (invalid settings reach plan() there): Ray retries once, then the run
    gets a 'failed' record, and the table reports it like a diverged run."""
    from tsvec_core import PlanConfig

    profile = bench.PROFILES["smoke"]
    good = ("builtin:pot", "gn", 0)
    bad = ("builtin:pot", "tsvec", 0)
    configs = {
        good: bench.run_config(profile, "gn", good[0], 0, {}),
        # iters=-1 only fails in plan() on the worker (the preparation's one-iteration warm-up
        # replaces iters, so the scene itself prepares fine).
        bad: dataclasses.replace(bench.run_config(profile, "tsvec", bad[0], 0, {}), iters=-1),
    }
    assert isinstance(configs[bad], PlanConfig)
    for sub in ("runs", "histories", "trajectories", "plots", "scenes"):
        (tmp_path / sub).mkdir()
    lines = []

    class Stream:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass

    bench_ray.run_on_ray(
        [good, bad],
        configs,
        profile=profile,
        out=tmp_path,
        steps=24,
        data_dir=None,
        stream=Stream(),
    )
    recs = {r["method"]: r for r in bench.load_records(tmp_path)}
    assert recs["gn"]["status"] != "failed"
    assert recs["tsvec"]["status"] == "failed" and recs["tsvec"]["failed"] is True
    assert "iters=-1" in recs["tsvec"]["error"]
    assert recs["tsvec"]["attempts"] == 2  # retried once, then reported
    assert not (tmp_path / "histories" / "pot__tsvec__s0.npz").exists()
    assert any("1 failed" in ln for ln in lines)
    md = bench.table_markdown(list(recs.values()))
    assert "1 (1 failed)" in md
    bench.write_csv(tmp_path / "results.csv", list(recs.values()))
    rows = {r["method"]: r for r in _rows(tmp_path)}
    assert rows["tsvec"]["status"] == "failed" and rows["tsvec"]["V"] == "nan"


def test_without_ray_installed_the_message_says_how_to_install(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert bench.bench_main([*ARGS, "--out", str(tmp_path), "--ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"tsvec bench: {bench_ray.INSTALL_HINT}" and "tsvec[cluster]" in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_ray_flags_need_ray(capsys, tmp_path):
    assert bench.bench_main([*ARGS, "--out", str(tmp_path), "--ray-workers", "2"]) == 2
    assert "--ray-workers needs --ray" in capsys.readouterr().err


def test_an_address_without_a_ray_head_fails_in_one_line(capsys, tmp_path):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'tsvec[cluster]')")
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert bench.bench_main([*ARGS, "--out", str(tmp_path), "--ray", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tsvec bench: --ray 127.0.0.1:{port}: no Ray head answers there")
    assert err.count("\n") == 1
    assert bench.bench_main([*ARGS, "--out", str(tmp_path), "--ray", "nohostport"]) == 2
    assert "give auto, HOST:PORT" in capsys.readouterr().err
