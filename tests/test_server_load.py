"""Several websocket clients at once against one studio: painting, planning, cancelling.

Each client speaks viser's protocol like a browser (tests/_viser_ws.py): it reports a camera,
clicks rays on the object (painting), sets the Plan tab and presses Plan / Cancel. Meanwhile a
prober requests ``GET /`` over plain HTTP. The session is shared (one scene, one ROI, one plan
queue with latest-wins); afterwards the server must have answered every probe, the worker is
alive, the ROI is a consistent 0/1 mask, the in-memory run list respects ``max_runs``, every
finished run is a complete result folder, and an oversized upload is refused while it arrives.

The real planner runs (tiny scene, 2 particles, T = 8: one compile, shared with
tests/test_persistence.py through the persistent JAX cache). Loopback only; bounded loops.
"""

from __future__ import annotations

import threading
import time
import urllib.request

import numpy as np
import pytest
from _tiny_studio import make_tiny_studio
from _viser_ws import ViserWsClient

N_CLIENTS = 5
ROUNDS = 6
MAX_RUNS = 4


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = make_tiny_studio(
        tmp_path_factory,
        upload_cap_mb=1.0,
        max_runs=MAX_RUNS,
        plan_defaults=dict(method="tsvec", n_particles=2, iters=6, steps=8),
        draw_hz=10.0,
    )
    yield s
    s.close()


def _get(url: str, timeout: float = 5.0) -> tuple[int, float]:
    t0 = time.monotonic()
    with urllib.request.urlopen(url, timeout=timeout) as r:
        r.read()
        return r.status, time.monotonic() - t0


def test_many_clients_paint_and_plan(studio):
    results = studio.results
    # Compile once up front (a real plan), so the clients' plans run and stream.
    studio.session.editor.set(np.ones(len(studio.session.editor.roi), np.float32))
    studio.planner.submit_plan(studio.planner.plan_request())
    assert studio.wait_idle(240), "the first (compiling) plan did not finish"
    n_done0 = len(results.list())
    assert n_done0 == 1
    studio.session.editor.clear()

    stop = threading.Event()
    probes: list[tuple[int, float]] = []
    probe_errors: list[BaseException] = []

    def prober():
        while not stop.is_set():
            try:
                probes.append(_get(studio.url + "/"))
            except BaseException as e:  # noqa: BLE001 - recorded and asserted below
                probe_errors.append(e)
            time.sleep(0.1)

    pt = threading.Thread(target=prober, daemon=True)
    pt.start()
    clients = [ViserWsClient(studio.port) for _ in range(N_CLIENTS)]
    errors: list[BaseException] = []

    def session(k: int, c: ViserWsClient) -> None:
        rng = np.random.default_rng(k)
        try:
            c.uuid("Plan")
            for _round in range(ROUNDS):
                for _ in range(3):  # paint from random directions onto the ball
                    d = rng.normal(size=3)
                    d /= np.linalg.norm(d)
                    c.click_scene(
                        0.5 - 3.0 * d, d, modifier=None if rng.random() < 0.8 else "cmd/ctrl"
                    )
                c.set("Iterations", int(rng.integers(20, 400)))
                c.click("Plan")
                time.sleep(float(rng.uniform(0.05, 0.4)))
                if rng.random() < 0.4:
                    c.click("Cancel")
                time.sleep(float(rng.uniform(0.0, 0.3)))
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=session, args=(k, c)) for k, c in enumerate(clients)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not any(t.is_alive() for t in threads), "a client session hung"
    assert studio.wait_idle(120), "the plan queue did not drain"
    busy_s = time.monotonic() - t0
    time.sleep(0.5)
    stop.set()
    pt.join(10)

    # An oversized upload is refused while it arrives (nothing buffered, that client told).
    big = clients[0]
    big._send(
        {
            "type": "FileTransferStartUpload",
            "source_component_uuid": big.uuid("Upload mesh"),
            "transfer_uuid": "load-test-big",
            "filename": "../huge.obj",
            "mime_type": "*/*",
            "part_count": 1000,
            "size_bytes": 2_000_000_000,
        }
    )
    t1 = time.monotonic()
    while time.monotonic() - t1 < 10 and not any("over the" in str(n) for n in big.notifications):
        time.sleep(0.05)
    assert any("over the 1 MB limit" in str(n) for n in big.notifications), big.notifications
    assert "load-test-big" not in studio.server.gui._current_file_upload_states

    # Painting from five browsers at once never races on scene handles (issue 14: 49 x
    # "Paint: RuntimeError: Cannot assign to 'visible' on a removed IcosphereHandle").
    races = [
        n for c in clients for n in c.notifications
        if "Error" in str(n.get("props", {}).get("body", "")) and "Paint" in str(n)
    ]  # fmt: skip
    assert not races, races[:3]
    for c in clients:
        assert c.error is None, c.error
        assert c.n_frames > 10, "a client stopped receiving updates"
        c.close()
    assert not errors, errors

    # The server answered HTTP throughout.
    assert not probe_errors, probe_errors[:3]
    assert len(probes) >= 5 and all(code == 200 for code, _ in probes)
    worst = max(dt for _, dt in probes)
    assert worst < 3.0, f"GET / took {worst:.2f} s under load"
    print(
        f"\n{N_CLIENTS} clients x {ROUNDS} rounds: {busy_s:.1f} s, {len(probes)} GET / probes, "
        f"median {np.median([d for _, d in probes]) * 1e3:.1f} ms, worst {worst * 1e3:.0f} ms, "
        f"runs finished {len(results.list()) - n_done0}"
    )

    # Shared session invariants.
    roi = np.asarray(studio.session.editor.roi)
    assert set(np.unique(roi)) <= {0.0, 1.0}
    assert studio.worker.alive and studio.worker.current() is None
    assert len(studio.session.runs) <= MAX_RUNS
    assert "Ready." in studio.ui.status.content
    # Every run that finished is a complete folder; nothing partial.
    listed = results.list()
    assert len(listed) >= n_done0 + 1, "no client plan finished or was kept as cancelled"
    assert not [p for p in results.root.rglob("*") if ".tmp" in p.name]
    for m in listed:
        d = results.run_dir(m["id"])
        assert sorted(p.name for p in d.iterdir()) == sorted([*m["files"], "manifest.json"])
