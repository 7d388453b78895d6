"""Scene preparation in a child process (app/studio/prepare_child.py): the result equals an
in-process load (same basis from the shared cache), and a newer Load kills a running one."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from _tiny_studio import make_tiny_studio


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = make_tiny_studio(tmp_path_factory, prepare_child_min_points=1)
    yield s
    s.close()


def test_child_prepared_scene_matches_in_process(studio, tmp_path):
    from app.studio.jobs import load_scene

    class Ctx:
        cancelled = False
        job_id = 0

        def progress(self, *a, **k):
            pass

        def check_cancelled(self):
            pass

    src = studio.session.prepared.source
    ref = load_scene(Ctx(), src, generation=0, scene_config=studio.scene_config,
                     cache_dir=tmp_path / "fresh")  # fmt: skip
    sc = studio.session.prepared.scene
    assert sc.basis_key == ref.scene.basis_key
    np.testing.assert_allclose(np.asarray(sc.evecs), np.asarray(ref.scene.evecs), atol=1e-6)


def test_a_newer_load_kills_the_running_preparation(studio, monkeypatch):
    import app.studio.prepare_child as pc

    procs = []
    real_popen = pc.subprocess.Popen

    def popen(*a, **k):
        p = real_popen(*a, **k)
        procs.append(p)
        return p

    monkeypatch.setattr(pc.subprocess, "Popen", popen)
    events = []
    real = studio._on_event
    monkeypatch.setattr(studio.worker, "_on_event", lambda ev: (events.append(ev), real(ev)))
    src = studio.session.prepared.source
    # A preparation far too big to finish soon (200k points, 1500 modes) ...
    big = dataclasses.replace(studio.scene_config, n_points=200_000, n_eig=1500)
    monkeypatch.setattr(studio.scenes, "_current_scene_config", lambda: big)
    first = studio.scenes.load_source(src)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60 and not procs:
        time.sleep(0.05)
    assert procs, "the preparation did not start a child process"
    time.sleep(1.0)
    # ... is replaced by a small one: the child is killed, the job ends as cancelled.
    monkeypatch.setattr(studio.scenes, "_current_scene_config", lambda: studio.scene_config)
    studio.scenes.load_source(src)
    assert studio.wait_idle(240)
    assert procs[0].poll() is not None and procs[0].returncode != 0  # killed, not finished
    kinds = [ev.kind for ev in events if ev.job_id == first]
    assert "cancelled" in kinds and "done" not in kinds, kinds
    assert len(studio.session.prepared.scene.points) == studio.scene_config.n_points
