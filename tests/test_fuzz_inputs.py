"""Fuzzed bad input through the same code paths as the upload button, "Import ROI", the Plan
button and the CLI: no crash, no traceback or server path in the message, the scene unchanged.

The corpus (>= 200 files, generated deterministically from a seed) covers: empty files,
random bytes, truncated OBJ/PLY(ascii + binary)/STL/OFF/GLB, wrong and missing extensions,
over-the-cap sizes, NaN/inf vertices, only-degenerate faces, out-of-range indices, mutated PLY
headers (bad format, negative/huge counts, unknown types, list vertices), and file names with
path separators, ``..`` and NUL.

Issue 14 added: >= 300 bad GUI values sent over the websocket to every number field,
dropdown, button and checkbox (1e300, NaN, ±inf, huge ints, negatives, strings, None, lists,
options that do not exist); small files shaped like the issue's expensive uploads (headers
declaring 40 M edges, 11 M vertices, a 1e9-element GLB accessor, OBJ without faces, random
OFF); eight unfinished uploads; large and tiny clouds; uploads parsed in a child process;
server paths in messages; ``tsvec plan --out`` / ``--weights`` checked before planning.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import trimesh
from _tiny_studio import make_tiny_studio

from tsvec_core._errors import TsvecInputError

CAP_MB = 0.5
EXTS = (".obj", ".ply", ".stl", ".off", ".glb")


def _mesh_bytes(mesh: trimesh.Trimesh, ext: str) -> bytes:
    data = mesh.export(file_type=ext.lstrip("."))
    return data.encode() if isinstance(data, str) else bytes(data)


def _ply_cloud(n=50, normals=True, color=True, fmt="binary_little_endian") -> bytes:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(n, 3))
    props = ["property float x", "property float y", "property float z"]
    cols = [pts.astype("<f4")]
    if normals:
        props += ["property float nx", "property float ny", "property float nz"]
        cols.append((pts / np.linalg.norm(pts, axis=1, keepdims=True)).astype("<f4"))
    header = f"ply\nformat {fmt} 1.0\nelement vertex {n}\n" + "\n".join(props)
    if color:
        header += "\nproperty uchar red\nproperty uchar green\nproperty uchar blue"
    header += "\nend_header\n"
    if fmt == "ascii":
        rows = np.concatenate(cols, axis=1)
        lines = [" ".join(f"{v:.5f}" for v in r) + (" 0 255 0" if color else "") for r in rows]
        return (header + "\n".join(lines) + "\n").encode()
    body = b""
    for i in range(n):
        for c in cols:
            body += c[i].tobytes()
        if color:
            body += bytes([0, 255, 0])
    return header.encode() + body


def _valid_files() -> dict[str, bytes]:
    box = trimesh.creation.box(extents=(1.0, 0.5, 0.25))
    out = {ext: _mesh_bytes(box, ext) for ext in EXTS}
    out[".ply-ascii"] = box.export(file_type="ply", encoding="ascii")
    out[".ply-cloud"] = _ply_cloud()
    return out


def bad_corpus() -> list[tuple[str, bytes, str]]:
    """``(file name, content, what)`` of files that must be refused."""
    rng = np.random.default_rng(1234)
    valid = _valid_files()
    cases: list[tuple[str, bytes, str]] = []
    for ext in EXTS:
        cases.append((f"empty{ext}", b"", "empty"))
        for k in range(15):
            n = int(rng.integers(1, 5000))
            cases.append((f"garbage{k}{ext}", rng.bytes(n), "random bytes"))
        cases.append((f"zeros{ext}", b"\x00" * 4096, "zeros"))
    for key, data in valid.items():
        ext = key.split("-")[0]
        if key == ".ply-cloud":
            continue
        # An OBJ has no declared counts: cut late, it is a valid smaller mesh (not "bad").
        fracs = (0.02, 0.1, 0.3, 0.5, 0.7) + (() if ext == ".obj" else (0.9, 0.97))
        for frac in fracs:
            cut = max(1, int(len(data) * frac))
            cases.append((f"truncated{int(frac * 100)}{ext}", data[:cut], f"truncated {key}"))
    # Wrong extensions: the content is not what the name says.
    obj = valid[".obj"]
    for ext in (".stl", ".ply", ".glb", ".off"):
        cases.append((f"obj_as{ext}", obj, "OBJ under another extension"))
    cases.append(("ply_as.obj", valid[".ply"], "binary PLY named .obj"))
    cases.append(("glb_as.off", valid[".glb"], "GLB named .off"))
    for name in ("mesh.exe", "mesh.txt", "mesh.npy", "mesh.pkl", "mesh", "mesh.obj.zip", ".obj"):
        cases.append((name, obj, "unsupported extension"))
    # Over the cap.
    big = int(CAP_MB * 1e6) + 1
    for ext in (".obj", ".ply", ".stl"):
        cases.append((f"huge{ext}", b"v 0 0 0\n" * (big // 8 + 1), "over the cap"))
    # NaN / inf / degenerate / bad indices.
    tri = "f 1 2 3\nf 1 3 4\n"
    for bad in ("nan", "inf", "-inf", "NaN"):
        cases.append(
            (f"{bad}.obj", f"v 0 0 0\nv 1 0 0\nv 0 1 0\nv {bad} 0 1\n{tri}".encode(), "NaN")
        )
    cases.append(("degenerate.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n", "degen"))
    cases.append(("same_point.obj", b"v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n", "degenerate"))
    cases.append(("collinear.off", b"OFF\n3 1 0\n0 0 0\n1 1 1\n2 2 2\n3 0 1 2\n", "degenerate"))
    cases.append(("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n", "index out of range"))
    cases.append(("noface.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"))
    cases.append(("nan.ply", _ply_nan(), "NaN in PLY"))
    # Mutated PLY headers.
    head_muts = [
        b"ply\nformat binary_middle_endian 1.0\nelement vertex 3\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex -3\nproperty float x\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n0 0 0\n",
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + b"\x00" * 64,
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n1\n",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar int x\nend_header\n1 1\n",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\n"
        b"end_header\n1 2\n",
        b"ply\nelement vertex 1\nproperty float x\nend_header\n1\n",
        b"ply\nformat ascii 1.0\nproperty float x\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n0 0 0\n",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\na b c\n",
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex 1\nnonsense line here\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        b"ply\nformat ascii 1.0\ncomment \xff\xfe\nelement vertex 1\nend_header\n",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
        b"plyx",
    ]
    for k, h in enumerate(head_muts):
        cases.append((f"header{k}.ply", h, "mutated PLY header"))
    # Random single-byte mutations of a binary PLY header (keep the body).
    ply = valid[".ply"]
    end = ply.find(b"end_header")
    for k in range(30):
        b = bytearray(ply)
        for _ in range(3):
            i = int(rng.integers(3, end))
            b[i] = int(rng.integers(0, 256))
        cases.append((f"mutated{k}.ply", bytes(b[: len(b) // 2]), "mutated + truncated PLY"))
    # Hostile file names (content refused too, so the scene must not change).
    for name in ("../../etc/passwd.obj", "..\\..\\win.obj", "a/b/c.ply", "nul\x00byte.obj",
                 "/abs/path.stl", "..", "../", "\x00", "CON.obj", "x" * 5000 + ".obj"):  # fmt: skip
        cases.append((name, b"\x00garbage\xff" * 3, "hostile name"))
    return cases


def _ply_nan() -> bytes:
    header = (
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n"
    )
    return header + b"0 0 0\nnan 1 0\n0 1 0\n"


def bad_roi_corpus() -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(7)
    cloud = _ply_cloud()
    out = [("roi.obj", b"v 0 0 0"), ("roi", cloud), ("roi.ply", b""), ("../x/roi.ply", b"ply")]
    for k in range(12):
        out.append((f"g{k}.ply", rng.bytes(int(rng.integers(1, 3000)))))
    for frac in (0.05, 0.3, 0.6, 0.9):
        out.append((f"t{int(100 * frac)}.ply", cloud[: int(len(cloud) * frac)]))
    out.append(("nocolor.ply", _ply_cloud(color=False)))  # no green: nothing to import
    out.append(("far.ply", _ply_cloud()))  # another object's points: nothing lands on the ball
    out.append(("nan.ply", _ply_nan()))
    out.append(("huge.ply", b"ply\n" + b"\x00" * (int(CAP_MB * 1e6) + 10)))
    return out


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = make_tiny_studio(tmp_path_factory, upload_cap_mb=CAP_MB)
    notes: list[tuple[str, str, bool]] = []
    real = s.notify

    def notify(title, body, *, error=False, client=None):
        notes.append((title, body, error))
        real(title, body, error=error, client=client)

    s.notify = notify
    s.notes = notes
    yield s
    s.close()


def _assert_clean_message(msg: str, studio) -> None:
    assert msg and "\n" not in msg.strip(), f"not one line: {msg!r}"
    assert "Traceback" not in msg and 'File "' not in msg, msg
    assert str(studio.data_dir) not in msg and "uploads/" not in msg, f"server path in {msg!r}"


def test_bad_uploads_through_the_upload_path(studio):
    corpus = bad_corpus()
    assert len(corpus) >= 200, len(corpus)
    before_scene, before_roi = studio.session.prepared, np.asarray(studio.session.editor.roi).copy()
    before_sources = [s.key for s in studio.scenes.all_sources()]
    for name, data, what in corpus:
        with pytest.raises(TsvecInputError) as ei:
            studio.scenes.upload_mesh(name, data)
        _assert_clean_message(str(ei.value), studio)
        assert studio.session.prepared is before_scene, (name, what)
    # The button callback (the guard) turns the same error into a notification, no exception.
    n0 = len(studio.notes)
    studio.ui.upload_btn._impl.value = __import__("viser").UploadedFile("bad.obj", b"\x00\x01")
    studio._guard("Upload")(studio.scenes.on_upload)(None)
    assert studio.notes[n0:] and studio.notes[-1][2] and "bad.obj" in studio.notes[-1][1]
    assert studio.wait_idle(30) and studio.worker.alive
    assert studio.session.prepared is before_scene
    np.testing.assert_array_equal(studio.session.editor.roi, before_roi)
    assert [s.key for s in studio.scenes.all_sources()] == before_sources, "bad uploads were listed"
    assert list(studio.upload_dir.iterdir()) == [], "bad uploads were kept on disk"


def test_bad_roi_imports(studio):
    from app.studio.painting import ROI_THRESHOLD

    studio.session.editor.clear()
    studio.session.editor.apply(np.arange(len(studio.session.editor.roi)) % 7 == 0)
    roi = np.asarray(studio.session.editor.roi).copy()
    for name, data in bad_roi_corpus():
        with pytest.raises(TsvecInputError) as ei:
            studio.brush.import_roi(name, data)
        _assert_clean_message(str(ei.value), studio)
        np.testing.assert_array_equal(studio.session.editor.roi, roi)
    assert int((np.asarray(studio.session.editor.roi) > ROI_THRESHOLD).sum()) == int(
        (roi > 0.1).sum()
    )
    assert list(studio.upload_dir.iterdir()) == []


def test_core_loaders_raise_only_input_errors(tmp_path):
    from tsvec_core._io import load_any, load_colored_ply, load_mesh

    for k, (name, data, _) in enumerate(bad_corpus()):
        ext = os.path.splitext(name.replace("\x00", ""))[1][:8] or ".bin"
        p = tmp_path / f"f{k}{ext}"
        p.write_bytes(data)
        for fn in (load_any, load_mesh, load_colored_ply):
            try:
                fn(p)
            except TsvecInputError as e:
                assert str(p) in str(e) or p.name in str(e), f"message does not name the file: {e}"
            # Files that a loader accepts are fine too (e.g. a cloud for load_colored_ply).


def test_plan_parameters_are_refused(studio):
    from app.studio.jobs import PlanRequest  # noqa: F401 - the type under test

    studio.session.editor.clear()
    studio.session.editor.apply(np.arange(len(studio.session.editor.roi)) % 3 == 0)
    base = studio.planner.plan_request()
    bad = []
    for v in (0, -1, -(10**9), 513, 10**6, 10**12):
        bad.append(("n_particles", dict(n_particles=v)))
    for v in (0, -5, 10**6, 10**12):
        bad.append(("iters", dict(iters=v)))
    for v in (0, 1, 2, -3, 2001, 10**9):
        bad.append(("steps", dict(steps=v)))
    for v in (0.0, -1.0, float("nan"), float("inf"), 1e9, -1e-9):
        bad.append(("kernel_length", dict(kernel_length=v)))
        bad.append(("step", dict(step=v)))
    for v in (float("nan"), float("inf"), -0.5, 2.0):
        bad.append(("init_noise", dict(init_noise=v)))
    for v in (0.0, -1.0, float("nan"), 1e9):
        bad.append(("report_every", dict(report_every=v)))
    for k in ("smooth", "align", "attach", "ergodic"):
        for v in (-1.0, float("nan"), float("inf"), 1e7):
            bad.append((k, dict(weights=dataclasses.replace(base.weights, **{k: v}))))
    bad.append(("n_particles × steps", dict(n_particles=512, steps=2000)))
    bad.append(("method", dict(method="magic")))
    bad.append(("SDF evaluation", dict(sdf_eval="exact")))
    bad.append(("ROI", dict(roi=np.zeros(7, np.float32))))
    bad.append(("empty", dict(roi=np.zeros_like(base.roi))))
    n_runs = len(studio.session.runs)
    for what, change in bad:
        req = base.replace(**change)
        with pytest.raises(TsvecInputError) as ei:
            studio.planner.submit_plan(req)
        msg = str(ei.value)
        _assert_clean_message(msg, studio)
        key = what.split(" ")[0]
        assert key in msg or what in ("ROI", "empty"), (what, msg)
    # Through the Plan button: widget values out of range -> a notification, no job.
    n0 = len(studio.notes)
    studio.ui.n_particles.value = 0
    studio.ui.plan_btn.value = True
    studio.ui.n_particles.value = 2
    assert any(e and "n_particles" in b for _, b, e in studio.notes[n0:]), studio.notes[n0:]
    assert not studio.worker.busy("plan") and len(studio.session.runs) == n_runs


def test_diverged_plan_keeps_the_previous_result(studio, monkeypatch):
    """The core stops on a non-finite V with status 'diverged' and the last finite state: the
    studio lists that run, shows the message, keeps the previous run selected."""
    from test_studio_server import FakePlan

    import tsvec_core._plan

    studio.session.editor.clear()
    studio.session.editor.apply(np.arange(len(studio.session.editor.roi)) % 3 == 0)
    good_fake = FakePlan(chunks=2, dt=0.0)
    monkeypatch.setattr(tsvec_core, "plan", good_fake)
    studio.planner.submit_plan(studio.planner.plan_request().replace(n_particles=2, steps=8))
    assert studio.wait_idle(30)
    good = studio.selected_run()
    assert good is not None and good.status != "diverged"

    def diverging(problem, config, on_progress=None, **kw):
        r = good_fake(problem, config, on_progress, **kw)
        return dataclasses.replace(
            r, status="diverged", message="V became NaN at iteration 3: kept the last finite state"
        )

    monkeypatch.setattr(tsvec_core, "plan", diverging)
    n0 = len(studio.notes)
    studio.planner.submit_plan(studio.planner.plan_request().replace(n_particles=2, steps=8))
    assert studio.wait_idle(30)
    assert (
        studio.session.runs[-1].status == "diverged"
        and "(diverged)" in studio.session.runs[-1].label
    )
    assert studio.selected_run() is good
    assert ("Plan diverged", "V became NaN at iteration 3: kept the last finite state", True) in (
        studio.notes[n0:]
    )
    # Both are saved (the manifest records the status).
    m = studio.results.list()
    assert [x["status"] for x in m[-2:]] == [good.status, "diverged"]


def test_cli_plan_arguments_exit_2_with_one_line(tmp_path, capsys):
    from app.cli import main

    ball = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=1).export(ball)
    bad_args = [
        ["--particles", "0"], ["--particles", "-3"], ["--particles", "1000000000"],
        ["--iters", "0"], ["--iters", "-1"], ["--step-size", "nan"], ["--step-size", "-1"],
        ["--step-size", "inf"], ["--kernel-length", "0"], ["--kernel-length", "-2"],
        ["--kernel-length", "1e12"], ["--weights", "1,2,3"], ["--weights", "a,b,c,d"],
        ["--weights=-1,1,1,1"], ["--weights", "nan,1,1,1"], ["--weights", "inf,1,1,1"],
        ["--out", str(tmp_path / "x.txt")], ["--seed", "-1"],
    ]  # fmt: skip
    for extra in bad_args:
        rc = main(["plan", "--scene", str(ball), "--quiet", *extra])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (extra, rc, err)
        assert len(err.splitlines()) == 1 and err.startswith("tsvec: error:"), (extra, err)
        assert "Traceback" not in err
    # Bad scene files (the same loaders as the upload path).
    # (The core keeps what a truncated OFF / ASCII PLY holds; the studio's upload check refuses
    # them, so the CLI subset leaves truncations out.)
    cli_cases = [c for c in bad_corpus() if not c[2].startswith("truncated")]
    for k, (name, data, _) in enumerate(cli_cases[::5]):
        ext = os.path.splitext(name.replace("\x00", ""))[1][:8] or ".bin"
        p = tmp_path / f"s{k}{ext}"
        p.write_bytes(data)
        rc = main(["plan", "--scene", str(p), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (name, rc, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (name, err)


def test_corpus_is_deterministic():
    a = [(n, len(d)) for n, d, _ in bad_corpus()]
    b = [(n, len(d)) for n, d, _ in bad_corpus()]
    assert a == b and len(a) >= 200


NUMBER_FIELDS = (
    "Particles", "Iterations", "Steps T", "Kernel length", "Step size", "Seed", "smooth",
    "align", "attach", "ergodic", "Init noise", "Update every (s)", "Longest side", "Points",
    "Eigenfunctions", "SDF steps", "Point size", "Brush radius",
)  # fmt: skip
BAD_NUMBERS = (
    1e300, -1e300, float("nan"), float("inf"), float("-inf"), 2**64 - 1, -(2**63), -5, -0.5,
    "abc", "5", "", True, None, [1, 2], {"a": 1},
)  # fmt: skip
BAD_CHOICES = {
    "Up axis": ("sideways", "", 3, None),
    "Units": ("furlong", "M", 1.0),
    "Method": ("magic", ["tsvec"]),
    "Format": ("exe", "../json"),
    "Point colors": (1, "Coverage!"),
    "Mode": (None, "paint"),
    "Radius in": ("km",),
    "Edit": ("Explode", 0),
    "Preset": ("Fastest",),
    "Show mesh": ("yes", 1, None),
    "Overlay all runs": ("true",),
    "Plan": (False, "x", 1),
    "Upload mesh": ({"name": "x.obj", "content": "AAAA"}, "x"),
}


def gui_fuzz_cases() -> list[tuple[str, object]]:
    """``(widget label, value)`` pairs a browser must not be able to store."""
    cases = [(label, v) for label in NUMBER_FIELDS for v in BAD_NUMBERS]
    cases += [(label, v) for label, vs in BAD_CHOICES.items() for v in vs]
    # Finite but absurd (issue 14: Longest side 1e308 was accepted); over the caps.
    cases += [("Longest side", v) for v in (1e308, 1e20, 0.0, 2e6)]
    cases += [("Particles", 513), ("Steps T", 2001), ("Step size", 50.0), ("Seed", 2**31)]
    return cases


def test_bad_gui_values_via_websocket(studio):
    """Every number field gets 1e300, NaN, ±inf, huge ints, negatives, strings, bools, None,
    lists; dropdowns, buttons and checkboxes get values that are not theirs. Nothing is stored
    or echoed to the other browser, the sender's widget gets its value back with a one-line
    message, nobody is disconnected, a new browser still gets the whole state, /healthz is 200
    and a plan can still be submitted."""
    import json as _json
    import time
    import urllib.request

    from _viser_ws import ViserWsClient

    cases = gui_fuzz_cases()
    assert len(cases) >= 300, len(cases)
    attacker, bystander = ViserWsClient(studio.port), ViserWsClient(studio.port)
    try:
        uuids = {label: attacker.uuid(label) for label, _ in cases}
        handles = {
            label: studio.server.gui._gui_input_handle_from_uuid[u] for label, u in uuids.items()
        }
        before = {label: h.value for label, h in handles.items()}
        assert attacker.replay_done.wait(20) and bystander.replay_done.wait(20)
        time.sleep(0.3)  # let server-side updates of the scene install settle
        n_att0, n_by0 = len(attacker.notifications), len(bystander.notifications)
        u_att0, u_by0 = len(attacker.updates), len(bystander.updates)
        for label, value in cases:
            attacker.set(label, value)
        no_value = ("Plan", "Edit", "Preset", "Upload mesh")  # buttons hold no value to restore
        expected_restores = {uuids[label] for label, _ in cases if label not in no_value}
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            restored = {u for u, up in attacker.updates[u_att0:] if "value" in up}
            if expected_restores <= restored and (
                len(attacker.notifications) - n_att0 >= len(cases)
            ):
                break
            time.sleep(0.1)
        assert attacker.error is None and bystander.error is None
        after = {label: h.value for label, h in handles.items()}
        assert after == before, {k: (before[k], after[k]) for k in before if before[k] != after[k]}
        # The sender got its old values back (and only those), the other browser nothing.
        for u, up in attacker.updates[u_att0:]:
            label = next((la for la, uu in uuids.items() if uu == u), None)
            if label is not None and "value" in up:
                assert up["value"] == before[label], (label, up)
        assert expected_restores <= {u for u, _ in attacker.updates[u_att0:]}
        assert not [u for u, _ in bystander.updates[u_by0:] if u in set(uuids.values())]
        bodies = [n.get("props", {}).get("body", "") for n in attacker.notifications[n_att0:]]
        assert len(bodies) >= len(cases), (len(bodies), len(cases))
        for b in bodies:
            _assert_clean_message(b, studio)
        assert any("Seed: 1e+300 is outside [0, 2147483647]; kept" in b for b in bodies), bodies
        assert any("Units: 'furlong' is not one of" in b for b in bodies)
        assert any("Longest side: 1e+308 is outside [1e-09, 1e+06]" in b for b in bodies), bodies
        # The widget's range is the core's bound (PLAN_BOUNDS within the studio's caps).
        assert any(b.startswith("Step size: 50") and "outside [1e-08, 10]" in b for b in bodies), (
            bodies
        )
        assert len(bystander.notifications) == n_by0, "the other browser was told"
        # A new browser gets the full state; health is fine; a valid value is echoed.
        newcomer = ViserWsClient(studio.port)
        try:
            assert newcomer.value("Seed") == before["Seed"]
            with urllib.request.urlopen(studio.url + "/healthz", timeout=20) as r:
                assert r.status == 200 and _json.loads(r.read())["ok"]
            attacker.set("Seed", 7)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 10 and newcomer.value("Seed") != 7:
                time.sleep(0.05)
            assert studio.ui.seed.value == 7 and newcomer.value("Seed") == 7
        finally:
            newcomer.close()
            studio.ui.seed.value = before["Seed"]
        assert studio.worker.alive
        studio.session.editor.set(np.ones(len(studio.session.editor.roi), np.float32))
        studio.planner.plan_request()  # the stored values still make a valid request
        validate = __import__("app.studio.jobs", fromlist=["validate_request"]).validate_request
        validate(studio.planner.plan_request(), len(studio.session.prepared.scene.points))
    finally:
        attacker.close()
        bystander.close()


def test_bad_scene_clicks_via_websocket(studio):
    """Rays with NaN, inf, zero or huge components and malformed pointer messages: nothing is
    painted or raised, a malformed message closes at most its sender's connection."""
    import time

    from _viser_ws import ViserWsClient

    nan, inf = float("nan"), float("inf")
    rays = [
        ((nan, 0, 0), (0, 0, 1)),
        ((0, 0, 3), (0, 0, 0)),
        ((1e308,) * 3, (-1, -1, -1)),
        ((0, 0, 3), (inf, 0, -1)),
        ((0, 0, 3), (1e-320, 0, 0)),
        ((0, 0, 3), (nan,) * 3),
    ]
    bystander = ViserWsClient(studio.port)
    sender = ViserWsClient(studio.port)
    try:
        bystander.uuid("Plan")
        sender.uuid("Plan")
        before = np.asarray(studio.session.editor.roi).copy()
        n0 = len(sender.notifications)
        for o, d in rays:
            sender.click_scene(o, d)
            sender.click_scene(o, d, modifier="cmd/ctrl")
        time.sleep(1.5)
        np.testing.assert_array_equal(studio.session.editor.roi, before)
        assert not [n for n in sender.notifications[n0:] if "Error" in str(n)]
        # Malformed: strings for the ray, a missing field (viser cannot decode it).
        sender._send({"type": "ScenePointerMessage", "event_type": "click",
                      "ray_origin": ["a", "b", "c"], "ray_direction": [0, 0, 1],
                      "screen_pos": [[0.5, 0.5]], "modifier": None})  # fmt: skip
        sender._send({"type": "ScenePointerMessage", "event_type": "click"})
        time.sleep(1.0)
        assert bystander.error is None, bystander.error
        newcomer = ViserWsClient(studio.port)
        newcomer.uuid("Plan")
        newcomer.close()
        assert studio.worker.alive
    finally:
        sender.close()
        bystander.close()


def test_validate_request_never_raises_type_errors(studio):
    """Values that bypass the GUI (a script calling submit_plan) still get a clean message."""
    base = studio.planner.plan_request()
    for field in ("n_particles", "iters", "steps", "kernel_length", "step", "init_noise"):
        for v in (10**300, -(10**300), "abc", None, True, [1]):
            with pytest.raises(TsvecInputError) as ei:
                studio.planner.submit_plan(base.replace(**{field: v}))
            _assert_clean_message(str(ei.value), studio)


def _ply_header(elements: list[tuple[str, int, list[str]]], fmt="binary_little_endian") -> bytes:
    lines = ["ply", f"format {fmt} 1.0"]
    for name, count, props in elements:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in props]
    return ("\n".join([*lines, "end_header"]) + "\n").encode()


XYZ = ["float x", "float y", "float z"]


def declared_work_corpus() -> list[tuple[str, bytes, str]]:
    """Small files shaped like issue 14's expensive uploads: each declares far more work than
    it holds (or than is accepted), and must be refused from its header, before parsing."""
    rng = np.random.default_rng(14)
    verts20 = rng.normal(size=(20, 3)).astype("<f4").tobytes()
    cases = [
        # 40 M edges + 20 vertices (the 40 MB file, here a few hundred bytes).
        ("edges.ply", _ply_header([("vertex", 20, XYZ),
                                   ("edge", 40_000_000, ["int vertex1", "int vertex2"])])
         + verts20 + b"\x00" * 64, "'edge' elements"),
        ("edges_uchar.ply", _ply_header([("vertex", 20, XYZ),
                                         ("edge", 40_000_000, ["uchar a"])]) + verts20,
         "'edge' elements"),
        ("edges_ascii.ply", _ply_header([("vertex", 3, XYZ), ("edge", 900_000, ["int a"])],
                                        "ascii") + b"0 0 0\n1 0 0\n0 1 0\n1\n2\n", "at least"),
        ("verts.ply", _ply_header([("vertex", 11_000_000, XYZ)]) + verts20, "'vertex' elements"),
        ("faces.ply", _ply_header([("vertex", 20, XYZ),
                                   ("face", 5_000_000, ["list uchar int vertex_indices"])])
         + verts20, "at least"),
        ("cloud300k.ply", _ply_header([("vertex", 300_000, XYZ)]) + verts20, "at least"),
        ("off_huge.off", b"OFF\n20000000 40000000 0\n0 0 0\n", "more than"),
        ("off_short.off", b"OFF\n100000 200000 0\n0 0 0\n1 0 0\n", "truncated OFF"),
        ("stl_count.stl", b"\x00" * 80 + (10**9).to_bytes(4, "little") + b"\x00" * 100,
         "declares 1,000,000,000 triangles"),
        ("glb_count.glb", _glb(count=10**9), "accessor 0 declares 1,000,000,000"),
        ("glb_view.glb", _glb(count=1000), "accessor 0 declares 1,000 elements"),
        ("glb_external.glb", _glb(count=3, uri="/srv/secret/mesh.bin"), "'mesh.bin'"),
        ("obj_points.obj", "".join(f"v {i} {i % 7} {i % 3}\n" for i in range(100)).encode(),
         "100 vertices and no faces"),
        ("random.off", b"OFF\n" + rng.bytes(300), "OFF"),
        ("words.off", b"OFF\nten twenty zero\n", "counts"),
    ]  # fmt: skip
    return cases


def _glb(count: int, uri: str | None = None) -> bytes:
    """A GLB with one triangle's positions buffer (36 bytes) whose accessor claims ``count``."""
    import json as _json
    import struct

    buf = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
    buffer = {"byteLength": len(buf)} | ({"uri": uri} if uri else {})
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [buffer],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(buf)}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }
    js = _json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), 0x4E4F534A) + js
    chunks += struct.pack("<II", len(buf), 0x004E4942) + buf
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def test_declared_work_is_refused_at_the_header(studio, tmp_path):
    from tsvec_core._io import load_any

    for name, data, expect in declared_work_corpus():
        with pytest.raises(TsvecInputError) as ei:
            studio.scenes.upload_mesh(name, data)
        msg = str(ei.value)
        _assert_clean_message(msg, studio)
        assert expect in msg and name in msg, (name, msg)
        assert "/srv/secret" not in msg
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(TsvecInputError):
            load_any(p)  # the CLI and the core get the same check
    assert list(studio.upload_dir.iterdir()) == []


def test_unfinished_uploads_are_bounded(studio):
    """Eight unfinished uploads (issue 14: 8 × 45 MB held ~300 MB): what is in flight is capped
    at twice the upload cap, and uploads that stop sending are dropped."""
    import time

    from _viser_ws import ViserWsClient

    states = studio.server.gui._current_file_upload_states
    c = ViserWsClient(studio.port)
    stall = studio.options.upload_stall_s
    try:
        button = c.uuid("Upload mesh")
        size = int(0.45e6)  # each under the 0.5 MB cap
        for k in range(8):
            c._send({"type": "FileTransferStartUpload", "source_component_uuid": button,
                     "transfer_uuid": f"inflight-{k}", "filename": f"m{k}.obj",
                     "mime_type": "*/*", "part_count": 10, "size_bytes": size})  # fmt: skip
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10 and sum("still arriving" in str(n)
                                                 for n in c.notifications) < 6:  # fmt: skip
            time.sleep(0.05)
        held = [k for k in states if str(k).startswith("inflight-")]
        assert len(held) == 2, held  # 2 × 0.45 MB fit in 1 MB, the other six were refused
        assert sum("still arriving" in str(n) for n in c.notifications) == 6
        studio.options.upload_stall_s = 0.3
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10 and (
            any(str(k).startswith("inflight-") for k in states)
            or sum("sent nothing" in str(n) for n in c.notifications) < 2
        ):
            time.sleep(0.05)
        assert not [k for k in states if str(k).startswith("inflight-")]
        assert sum("sent nothing" in str(n) for n in c.notifications) == 2
        assert c.error is None
    finally:
        studio.options.upload_stall_s = stall
        c.close()


def test_big_clouds_are_sampled_down_small_ones_refused(studio):
    """A cloud with more points than Preparation → Points is sampled down (like a mesh), one
    with fewer than the basis needs is refused at once (the issue's 20-point file failed only
    after 205 s in the worker). Changes the scene: keep this test last."""
    tiny = _ply_cloud(n=20)
    with pytest.raises(TsvecInputError) as ei:
        studio.scenes.upload_mesh("tiny.ply", tiny)
    assert "20 points is too small" in str(ei.value), ei.value
    n_cap = int(studio.ui.npts_num.value)
    studio.scenes.upload_mesh("big.ply", _ply_cloud(n=3000))
    assert studio.wait_idle(240)
    assert studio.session.prepared is not None and studio.session.prepared.source.name == "big"
    assert len(studio.session.prepared.scene.points) == n_cap == 400
    assert studio.session.prepared.roi_from_file and studio.session.editor.n_painted > 0


def test_large_uploads_parse_in_a_child_process(studio, monkeypatch):
    """Uploads over ``parse_inline_mb`` are parsed in a child process (time and memory
    limits, the GIL stays free for the server); the scene job reuses its arrays. Here every
    upload goes to the child (threshold 0)."""
    from app.studio.parse_child import parsed_path

    monkeypatch.setattr(studio.options, "parse_inline_mb", 0.0)
    # Refused in the child: the message still names the upload, not the server's path.
    for name, data in (("bad.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
                       ("bad.glb", _valid_files()[".glb"][:-40])):  # fmt: skip
        with pytest.raises(TsvecInputError) as ei:
            studio.scenes.upload_mesh(name, data)
        _assert_clean_message(str(ei.value), studio)
        assert name in str(ei.value)
    monkeypatch.setattr(studio.options, "parse_timeout_s", 0.05)
    with pytest.raises(TsvecInputError, match="took more than 0.05 s to read"):
        studio.scenes.upload_mesh("slow.obj", _valid_files()[".obj"])
    left = [p.name for p in studio.upload_dir.iterdir() if "bad" in p.name or "slow" in p.name]
    assert left == [], left
    monkeypatch.setattr(studio.options, "parse_timeout_s", 120.0)
    studio.scenes.upload_mesh("box.obj", _valid_files()[".obj"])
    src = studio.uploads.sources[-1]
    assert parsed_path(src.path).is_file()  # what the child parsed, used by the scene job
    assert studio.wait_idle(240)
    assert (
        studio.session.prepared.source.key == src.key
        and studio.session.prepared.scene.mesh is not None
    )
    assert studio.session.prepared.scene.name == "box"


def test_no_server_path_reaches_a_browser(studio, monkeypatch):
    """Messages that would carry a server path (a results folder that cannot be written, a
    file the core names with its path) reach the browser without it."""
    import time

    from _viser_ws import ViserWsClient
    from test_studio_server import FakePlan

    import tsvec_core._plan

    c = ViserWsClient(studio.port)
    try:
        c.uuid("Plan")
        root = studio.results.root

        def refuse(*a, **k):
            raise PermissionError(13, "Permission denied", str(root / ".tmp-20300101-x"))

        monkeypatch.setattr(studio.results, "save_run", refuse)
        monkeypatch.setattr(tsvec_core, "plan", FakePlan(chunks=2, dt=0.0))
        studio.session.editor.set(np.ones(len(studio.session.editor.roi), np.float32))
        studio.planner.submit_plan(studio.planner.plan_request().replace(n_particles=2, steps=8))
        assert studio.wait_idle(60)
        studio.notify("Scene", f"{studio.upload_dir / 'ab12-x.obj'}: cannot parse", error=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10 and len(c.notifications) < 2:
            time.sleep(0.05)
        bodies = [str(n.get("props", {}).get("body", "")) for n in c.notifications]
        assert any("could not save run" in b and "Permission denied" in b for b in bodies), bodies
        assert any(b.startswith("ab12-x.obj: cannot parse") for b in bodies), bodies
        for b in bodies:
            assert str(studio.data_dir) not in b and str(root) not in b and "/tmp/" not in b, b
    finally:
        c.close()


def test_cli_out_and_negative_values_fail_before_planning(tmp_path, capsys, monkeypatch):
    """``--out`` is checked before the scene is even read (the scene here does not exist, so an
    --out error proves the order); no folder is created outside the working directory."""
    from app.cli import _check_out, main

    missing = tmp_path / "no_such_scene.obj"
    gone = f"/nonexistent_tsvec_{os.getpid()}"
    for out, expect in ((f"{gone}/x.json", "does not exist"), ("/proc/x.json", "cannot create"),
                        (str(tmp_path), "use a .json"), (f"{tmp_path}/d.json/", "")):  # fmt: skip
        if out.endswith("/"):
            (tmp_path / "d.json").mkdir()
            out, expect = out.rstrip("/"), "is a folder"
        rc = main(["plan", "--scene", str(missing), "--quiet", "--out", out])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "--out" in err and expect in err, err
    assert not os.path.exists(gone)
    # argparse takes "-1,1,1,1" for an option: the message says how to pass it.
    with pytest.raises(SystemExit) as ei:
        main(["plan", "--scene", str(missing), "--weights", "-1,1,1,1"])
    err = capsys.readouterr().err.strip()
    assert ei.value.code == 2 and "--weights=VALUE" in err and len(err.splitlines()) == 1, err
    rc = main(["plan", "--scene", str(missing), "--quiet", "--weights=-1,1,1,1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "smooth=-1.0 must be" in err, err
    # Inside the working directory a missing sub-folder is created (the user named it).
    monkeypatch.chdir(tmp_path)
    _check_out("runs/today/x.json")
    assert (tmp_path / "runs" / "today").is_dir() and not list((tmp_path / "runs/today").iterdir())
