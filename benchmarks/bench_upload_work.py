"""Work per upload (issue 14, item 3): big clouds and a header declaring 40 M edges, against a
real studio, while a prober requests ``GET /`` every 0.1 s and a websocket client stays on.

Run:  OPENBLAS_NUM_THREADS=1 python benchmarks/bench_upload_work.py [--points 20000]
Prints one line per upload: time until it was refused or until the scene was ready (points and
SDF), the peak RSS of the server process so far (the child parser is a separate process), the
worst ``GET /`` latency meanwhile, and whether the websocket client stayed connected.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def cloud_ply(n: int, seed: int = 0) -> bytes:
    """A binary cloud on a unit sphere, float x,y,z only (12 bytes a point, the shape of the
    issue's files: 300k points = 3.6 MB, 2M = 24 MB; no normals, no colour)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    return head.encode() + p.astype("<f4").tobytes()


def edges_ply(n_edges: int) -> bytes:
    """20 vertices and a header declaring ``n_edges`` edges (the body holds a few)."""
    verts = np.random.default_rng(1).normal(size=(20, 3)).astype("<f4").tobytes()
    head = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 20\nproperty float x\n"
        "property float y\nproperty float z\n"
        f"element edge {n_edges}\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )
    return head.encode() + verts + b"\x00" * 800


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=20000, help="Preparation -> Points")
    ap.add_argument("--sdf-steps", type=int, default=100)
    args = ap.parse_args()

    from _viser_ws import ViserWsClient

    from app.studio.server import Studio, StudioOptions
    from tsvec_core._errors import TsvecInputError
    from tsvec_core._scene import SceneConfig
    from tsvec_core._sdf import SdfConfig

    tmp = Path(tempfile.mkdtemp(prefix="bench-upload-"))
    meshes = tmp / "meshes"
    meshes.mkdir()
    trimesh.creation.icosphere(subdivisions=2).export(meshes / "ball.obj")
    (meshes / "index.json").write_text(json.dumps([{"name": "ball", "file": "ball.obj"}]))
    studio = Studio(
        StudioOptions(
            data_dir=tmp / "data",
            cache_dir=tmp / "cache",
            port=0,
            mesh_dir=meshes,
            scene_config=SceneConfig(n_points=args.points),
            sdf_config=SdfConfig(steps=args.sdf_steps),
            initial_scene="ball",
            warmup=False,
            upload_cap_mb=50.0,
        )
    )
    assert studio.wait_scene_ready(600)
    client = ViserWsClient(studio.port)
    client.uuid("Plan")
    cases = [
        ("cloud300k.ply", cloud_ply(300_000)),
        ("cloud2M.ply", cloud_ply(2_000_000, seed=2)),
        ("edges40M.ply", edges_ply(40_000_000)),
    ]
    print(f"studio: Points = {args.points}, SDF steps = {args.sdf_steps}, 2-core CPU")
    for name, data in cases:
        worst = [0.0]
        stop = threading.Event()

        def probe(worst=worst, stop=stop) -> None:
            while not stop.is_set():
                t = time.monotonic()
                try:
                    with urllib.request.urlopen(studio.url + "/", timeout=60) as r:
                        r.read()
                except OSError:
                    pass
                worst[0] = max(worst[0], time.monotonic() - t)
                time.sleep(0.1)

        th = threading.Thread(target=probe, daemon=True)
        th.start()
        t0 = time.monotonic()
        outcome = ""
        try:
            studio.scenes.upload_mesh(name, data)
            ok = studio.wait_idle(900)
            p = studio.session.prepared
            outcome = (
                f"prepared {len(p.scene.points)} points"
                if ok and p is not None and p.source.name == name.rsplit(".", 1)[0]
                else "not prepared"
            )
        except TsvecInputError as e:
            outcome = f"refused: {str(e)[:90]}"
        dt = time.monotonic() - t0
        stop.set()
        th.join(70)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(
            f"{name}: {len(data) / 1e6:.1f} MB, {dt:.1f} s, {outcome}; server peak RSS so far "
            f"{rss:.0f} MB; worst GET / {worst[0] * 1e3:.0f} ms; websocket "
            f"{'connected' if client.error is None else 'DROPPED'}"
        )
    client.close()
    studio.close()


if __name__ == "__main__":
    main()
