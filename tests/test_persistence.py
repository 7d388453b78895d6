"""Results survive a ``kill -9`` of the server: the real ``tsvec serve --headless`` process.

1. start the server on a temp data dir (tiny ball scene), plan through a websocket client
   (the browser's messages), wait for the result folder;
2. start a long plan and ``kill -9`` the process while it runs;
3. plant leftovers of an interrupted write (``.tmp-`` folder, a run folder without manifest);
4. restart on the same data dir: the finished run is listed (Run dropdown, status.json) and
   selected (its trajectory is drawn), the files load with ``tsvec_core.load_trajectory``,
   the leftovers are gone and nothing partial remains.

Loopback only; every wait is bounded.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _viser_ws import ViserWsClient

from app.defaults import jax_cache_dir

REPO = Path(__file__).resolve().parents[1]


def _wait(cond, timeout, what, proc=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"server exited ({proc.returncode}) while waiting for {what}")
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _start(data: Path, meshes: Path, log: Path) -> subprocess.Popen:
    env = dict(os.environ)
    env.update(
        OPENBLAS_NUM_THREADS="1",
        TSVEC_STATIC_MESHES=str(meshes),
        TSVEC_JAX_CACHE=str(jax_cache_dir()),
        PYTHONPATH=str(REPO),
    )
    env.pop("TSVEC_HOST", None)
    cmd = [sys.executable, "-m", "app.serve", "--headless", "--port", "0", "--data-dir",
           str(data), "--scene", "ball", "--points", "400", "--eig", "12", "--sdf-steps", "30",
           "--no-warmup"]  # fmt: skip
    return subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT
    )


def _port(log: Path, proc) -> int:
    def find():
        m = re.search(r"event=listening .*port=(\d+)", log.read_text(errors="replace"))
        return int(m.group(1)) if m else None

    return _wait(find, 60, "the 'listening' log line", proc)


def _status(data: Path) -> dict:
    try:
        return json.loads((data / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def _ready(data: Path, proc) -> bool:
    """This process's heartbeat (not a stale one of a killed server) says the scene is ready."""
    st = _status(data)
    return st.get("pid") == proc.pid and bool(st.get("scene_ready"))


def _complete_runs(results: Path) -> list[Path]:
    return sorted(p for p in results.glob("2*") if (p / "manifest.json").is_file())


@pytest.fixture
def dirs(tmp_path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.icosphere(subdivisions=2, radius=0.5).export(meshes / "ball.obj")
    (meshes / "index.json").write_text(json.dumps([{"name": "ball", "file": "ball.obj"}]))
    return tmp_path / "data", meshes, tmp_path


def test_kill_during_plan_keeps_finished_results(dirs):
    from tsvec_core._trajectory_io import load_trajectory

    data, meshes, tmp = dirs
    results = data / "results"
    proc = _start(data, meshes, tmp / "log1.txt")
    client = None
    try:
        port = _port(tmp / "log1.txt", proc)
        _wait(lambda: _ready(data, proc), 120, "the ball scene", proc)
        client = ViserWsClient(port)
        client.set("Particles", 2)
        client.set("Iterations", 6)
        client.set("Steps T", 8)
        client.click_scene([0.5, 0.5, 3.0], [0.0, 0.0, -1.0])  # paint the top of the ball
        time.sleep(0.5)
        client.click("Plan")
        _wait(lambda: len(_complete_runs(results)) == 1, 150, "the first result folder", proc)
        # A long plan (same shapes: already compiled), killed while it runs.
        client.set("Iterations", 100_000)
        # The paper's update has no stopping rule: the plan is still running when killed.
        client.set("TSVEC update", "paper")
        time.sleep(0.3)
        client.click("Plan")
        _wait(lambda: _plan_running(tmp), 60, "the second plan to start", proc)
        time.sleep(1.0)
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert len(_complete_runs(results)) == 1, "the killed plan must not leave a result"
    first = _complete_runs(results)[0]

    # Leftovers of a write interrupted by a crash (what a kill between files would leave).
    partial = results / ".tmp-20250101-000000-0009-ball-tsvec-abcdef"
    partial.mkdir()
    (partial / "trajectory.json").write_text('{"format": "tsvec-traj')
    no_manifest = results / "20250101-000000-0008-ball-tsvec"
    no_manifest.mkdir()
    (no_manifest / "trajectory.json").write_text("{}")
    (first / ".joint_trajectory.json.abc123.tmp").write_text("partial")

    proc = _start(data, meshes, tmp / "log2.txt")
    client = None
    try:
        port = _port(tmp / "log2.txt", proc)
        log2 = (tmp / "log2.txt").read_text()
        assert "event=results_restored count=1 removed_partial=2 quarantined=1" in log2, log2
        _wait(lambda: _ready(data, proc), 120, "the ball scene again", proc)
        assert _status(data)["runs"] == 1
        client = ViserWsClient(port)
        opts = _wait(lambda: client.props("Run").get("options"), 20, "the run list")
        assert len(opts) == 1 and opts[0].startswith("#1 tsvec"), opts
        # The restored run is selected and bound to the reloaded ball: its trajectory is drawn.
        _wait(lambda: "/result/best" in client.scene_nodes, 20, "the restored trajectory")
        assert proc.poll() is None
    finally:
        if client is not None:
            client.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)

    assert not partial.exists() and not no_manifest.exists()
    # A run folder without a manifest is not one of our crash leftovers: set aside, not deleted.
    kept = results / ".quarantine" / no_manifest.name
    assert (kept / "trajectory.json").read_text() == "{}"
    assert (
        "no manifest.json"
        in (results / ".quarantine" / f"{no_manifest.name}.reason.txt").read_text()
    )
    leftovers = [p for p in results.rglob("*") if ".tmp" in p.name]
    assert leftovers == []
    manifest = json.loads((first / "manifest.json").read_text())
    assert manifest["status"] == "max_iters" and manifest["iterations"] == 6
    for name, info in manifest["files"].items():
        assert (first / name).stat().st_size == info["bytes"], name
    assert set(manifest["files"]) >= {
        "trajectory.json", "metrics.json", "config.json", "roi.ply", "arrays.npz"
    }  # fmt: skip
    traj = load_trajectory(first / "trajectory.json")
    T = traj.Ts_mesh_waypoint
    assert T.shape == (8, 7) and np.all(np.isfinite(T))
    assert traj.particles is not None and traj.particles.shape == (2, 8, 7)
    cfg = json.loads((first / "config.json").read_text())
    assert cfg["request"]["n_particles"] == 2 and cfg["request"]["steps"] == 8
    from tsvec_core._io import load_colored_ply

    roi = load_colored_ply(first / "roi.ply")
    assert len(roi.points) == 400 and 0 < int((roi.roi > 0.5).sum()) < 400


def _plan_running(tmp: Path) -> bool:
    """The log shows a plan job started after the first result was saved."""
    text = (tmp / "log1.txt").read_text(errors="replace")
    return "Plan (tsvec): started" in text.rsplit("result saved", 1)[-1]


# ---- the store on its own (no server) ---------------------------------------------------------
def _store_with_runs(root: Path, n: int = 2):
    from app.studio.results import ResultStore

    store = ResultStore(root)
    ids = []
    for k in range(n):
        rid = store.new_id("ball", "tsvec")
        store.save_run(rid, {"trajectory.json": b'{"k": %d}' % k, "arrays.npz": b"x" * 64},
                       {"status": "max_iters"})  # fmt: skip
        ids.append(rid)
    return store, ids


def test_restore_checks_sha256_and_quarantines(tmp_path):
    """A same-size byte flip, a renamed and a copied run folder: none is listed, none is
    deleted (issue 14: the flip was listed and selected, the renamed folder deleted)."""
    import shutil

    from app.studio.results import ResultStore

    root = tmp_path / "results"
    store, (a, b) = _store_with_runs(root, 2)
    traj = root / a / "trajectory.json"
    data = bytearray(traj.read_bytes())
    data[3] ^= 0x01  # same size, different bytes
    traj.write_bytes(bytes(data))
    renamed = root / "20300101-000000-0042-ball-tsvec"
    os.rename(root / b, renamed)
    store2, (c,) = _store_with_runs(tmp_path / "other", 1)
    copy = root / "20300101-000000-0043-ball-tsvec"
    shutil.copytree(store2.run_dir(c), copy)

    reopened = ResultStore(root)
    assert reopened.list() == []
    why = dict(reopened.quarantined_at_start)
    assert "sha256" in why[a] and "renamed or copied" in why[renamed.name], why
    assert "renamed or copied" in why[copy.name]
    q = root / ".quarantine"
    assert bytes(data) == (q / a / "trajectory.json").read_bytes()  # kept as it was
    assert (q / renamed.name / "manifest.json").is_file() and (q / copy.name).is_dir()
    assert reopened.removed_at_start == []


def test_damage_after_start_is_refused_on_read(tmp_path):
    from tsvec_core._errors import TsvecInputError

    store, (a,) = _store_with_runs(tmp_path / "results", 1)
    assert store.file_path(a, "trajectory.json").read_bytes() == b'{"k": 0}'
    (store.run_dir(a) / "trajectory.json").write_bytes(b'{"k": 9}')
    with pytest.raises(TsvecInputError) as ei:
        store.file_path(a, "trajectory.json")
    assert "sha256" in str(ei.value) and str(tmp_path) not in str(ei.value)


def test_upload_cap_holds_on_disk_across_restarts(tmp_path_factory):
    """uploads/ left by earlier runs: the newest 20 are listed again, older ones, unfinished
    writes and orphaned parse results are deleted at start."""
    import dataclasses
    import shutil

    from _tiny_studio import make_tiny_studio

    from app.studio.uploads import MAX_UPLOADS_LISTED

    s = make_tiny_studio(tmp_path_factory)
    data = s.data_dir
    s.close()
    up = data / "uploads"
    box = trimesh.creation.box().export(file_type="obj").encode()
    for k in range(MAX_UPLOADS_LISTED + 5):
        p = up / f"{k:08x}-box{k}.obj"
        p.write_bytes(box)
        os.utime(p, (1_000_000 + k, 1_000_000 + k))
    (up / "0000abcd-half.obj.part").write_bytes(box[:10])
    (up / "0000abce-gone.obj.parsed.npz").write_bytes(b"x")
    kept_parse = up / f"{MAX_UPLOADS_LISTED + 4:08x}-box{MAX_UPLOADS_LISTED + 4}.obj.parsed.npz"
    kept_parse.write_bytes(b"x")

    from app.studio.server import Studio

    s2 = Studio(dataclasses.replace(s.options, port=0))
    try:
        names = sorted(p.name for p in up.iterdir())
        uploads = [n for n in names if n.endswith(".obj")]
        assert len(uploads) == MAX_UPLOADS_LISTED
        assert uploads[0] == f"{5:08x}-box5.obj"  # the five oldest went
        assert kept_parse.name in names and len(names) == MAX_UPLOADS_LISTED + 1
        listed = [src.label for src in s2.scenes.all_sources() if src.kind == "upload"]
        assert len(listed) == MAX_UPLOADS_LISTED and "upload: box24.obj" in listed
    finally:
        s2.close()
        shutil.rmtree(up, ignore_errors=True)
