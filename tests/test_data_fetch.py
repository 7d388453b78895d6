"""``tsvec data fetch`` against a local mirror on 127.0.0.1 (never the real internet).

The mirror is a folder laid out by URL path (``/<owner>/<repo>/<commit>/<path>``) whose files
link to the reference copies of the data set (``../shared`` or ``$TSVEC_DATA_DIR`` /
``$TSVEC_MESH_DIR``, see tests/_data.py); a small HTTP server in a thread serves it. Tests that
need the reference copies skip with a reason when they are absent.
"""

from __future__ import annotations

import hashlib
import http.server
import io
import os
import shutil
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from _data import data_file, needs_files

from app import data_fetch as df

needs_shared = needs_files(
    *(e.path for e in df.FILES),
    "benchmark_scenes/spot/spot.obj",
    what="reference copies of the data set",
)


def _ref(rel: str) -> Path:
    """The reference copy of a data-set file (``benchmark_scenes/...`` or ``meshes/...``)."""
    p = data_file(rel)
    assert p is not None, rel
    return p


def _upstream_copy(entry: df.DataFile) -> Path | None:
    """The local file whose bytes equal the upstream file of ``entry``."""
    if entry.kind == "derived":
        # meshes/spot.obj comes from odedstein's spot.obj, the same blob as tsvec's spot.obj.
        assert entry.path == "meshes/spot.obj"
        return data_file("benchmark_scenes/spot/spot.obj")
    return data_file(entry.path)


class _Mirror:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.requests: list[str] = []
        mirror = self

        class Handler(http.server.SimpleHTTPRequestHandler):
            def __init__(self, *a, **kw):
                super().__init__(*a, directory=str(root), **kw)

            def do_GET(self):  # noqa: N802 (http.server's name)
                mirror.requests.append(self.path)
                super().do_GET()

            def log_message(self, *args):  # keep pytest output clean
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def path_of(self, entry: df.DataFile) -> Path:
        assert entry.url is not None
        return self.root / urlsplit(entry.url).path.lstrip("/")

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=5)


@pytest.fixture
def mirror(tmp_path: Path) -> Iterator[_Mirror]:
    root = tmp_path / "mirror"
    for entry in df.FILES:
        if entry.kind in ("download", "derived"):
            dest = root / urlsplit(entry.url).path.lstrip("/")
            dest.parent.mkdir(parents=True, exist_ok=True)
            src = _upstream_copy(entry)
            if src is not None and src.exists():
                os.symlink(src.resolve(), dest)
    m = _Mirror(root)
    yield m
    m.close()


def _run(data: Path, base_url: str, *extra: str) -> int:
    return df.fetch_main(["--data-dir", str(data), "--base-url", base_url, *extra])


def _part_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.name.endswith(".part")]


@needs_shared
def test_table_matches_reference_copies():
    # Every sha256/size in the code equals our reference copy (generated ones included).
    for entry in df.FILES:
        ref = _ref(entry.path)
        assert ref.is_file(), entry.path
        assert ref.stat().st_size == entry.size, entry.path
        assert df.sha256_file(ref) == entry.sha256, entry.path
    # Derived: the upstream checksum is that of the unmodified upstream copy.
    spot = next(e for e in df.FILES if e.path == "meshes/spot.obj")
    assert df.sha256_file(_upstream_copy(spot)) == spot.source_sha256


def test_table_is_pinned_and_excludes_restricted_files():
    for entry in df.FILES:
        assert "restricted" not in entry.path and "pig_poisson" not in entry.path
        if entry.kind == "generated":
            assert entry.url is None and entry.path in df.GENERATORS
            continue
        assert entry.url and entry.url.startswith("https://raw.githubusercontent.com/")
        commit = urlsplit(entry.url).path.split("/")[3]
        assert len(commit) == 40 and all(c in "0123456789abcdef" for c in commit), entry.url
    assert {e.scene for e in df.FILES} == set(df.SCENES)
    assert len({e.path for e in df.FILES}) == len(df.FILES)


@needs_shared
def test_fetch_everything_then_skip(mirror: _Mirror, tmp_path: Path, capsys):
    data = tmp_path / "data"
    assert _run(data, mirror.url) == 0
    out = capsys.readouterr().out
    for entry in df.FILES:
        dest = data / entry.path
        if entry.kind == "manual":
            assert not dest.exists(), entry.path
            continue
        assert dest.is_file(), entry.path
        # Derived and generated files come out byte-identical to our reference copies.
        assert df.sha256_file(dest) == entry.sha256, entry.path
    assert "restricted" not in out and not (data / "meshes" / "restricted").exists()
    assert _part_files(data) == []
    n_downloads = sum(e.kind in ("download", "derived") for e in df.FILES)
    assert len(mirror.requests) == n_downloads

    # Second run: everything verifies, nothing is downloaded again.
    mirror.requests.clear()
    assert _run(data, mirror.url) == 0
    assert mirror.requests == []
    lines = capsys.readouterr().out.splitlines()
    assert not [ln for ln in lines if ln.strip().startswith(("fetched", "FAILED", "warning"))]

    # --force downloads again.
    assert _run(data, mirror.url, "--scene", "hand", "--force") == 0
    assert len(mirror.requests) == sum(
        e.scene == "hand" and e.kind in ("download", "derived") for e in df.FILES
    )


@needs_shared
def test_checksum_mismatch_writes_nothing(mirror: _Mirror, tmp_path: Path, capsys):
    entry = next(e for e in df.FILES if e.path == "benchmark_scenes/hand/hand_colored.ply")
    bad = mirror.path_of(entry)
    data_bytes = bytearray(bad.read_bytes())
    data_bytes[1000] ^= 0xFF  # same size, one byte flipped
    bad.unlink()
    bad.write_bytes(bytes(data_bytes))

    data = tmp_path / "data"
    assert _run(data, mirror.url, "--scene", "hand") == 1
    err = capsys.readouterr().err
    assert "checksum mismatch" in err and "hand_colored.ply" in err
    assert not (data / entry.path).exists()
    assert _part_files(data) == []
    # The scene's other files were still fetched and verified.
    ok = data / "benchmark_scenes" / "hand" / "hand.ply"
    assert df.sha256_file(ok) == next(e.sha256 for e in df.FILES if e.path.endswith("hand.ply"))


@needs_shared
def test_derived_file_with_wrong_upstream_is_refused(mirror: _Mirror, tmp_path: Path, capsys):
    # A spot.obj without normals upstream would transform to the right bytes, but the upstream
    # checksum is checked first.
    spot = next(e for e in df.FILES if e.path == "meshes/spot.obj")
    up = mirror.path_of(spot)
    up.unlink()
    shutil.copyfile(_ref("meshes/spot.obj"), up)
    assert _run(tmp_path / "d", mirror.url, "--scene", "spot") == 1
    assert "meshes/spot.obj (upstream" in capsys.readouterr().err
    assert not (tmp_path / "d" / "meshes" / "spot.obj").exists()


@needs_shared
def test_missing_file_is_an_error(mirror: _Mirror, tmp_path: Path, capsys):
    entry = next(e for e in df.FILES if e.path == "benchmark_scenes/torus/torus_colored.ply")
    mirror.path_of(entry).unlink()
    assert _run(tmp_path / "data", mirror.url, "--scene", "torus") == 1
    err = capsys.readouterr().err
    assert "HTTP 404" in err and "torus_colored.ply" in err
    assert not (tmp_path / "data" / entry.path).exists()


@needs_shared
def test_oversized_response_is_refused(mirror: _Mirror, tmp_path: Path, capsys):
    entry = next(e for e in df.FILES if e.path == "benchmark_scenes/hand/hand.ply")
    p = mirror.path_of(entry)
    blob = p.read_bytes() + b"\0" * 100_000
    p.unlink()
    p.write_bytes(blob)
    assert _run(tmp_path / "data", mirror.url, "--scene", "hand") == 1
    assert "more than the expected" in capsys.readouterr().err
    assert not (tmp_path / "data" / entry.path).exists()


@needs_shared
def test_existing_bad_file_is_replaced_and_manual_file_verified(
    mirror: _Mirror, tmp_path: Path, capsys
):
    data = tmp_path / "data"
    target = data / "benchmark_scenes" / "bunny" / "bunny_colored.ply"
    target.parent.mkdir(parents=True)
    target.write_bytes(b"truncated")
    # A manual file the user placed: verified, not fetched.
    closed = data / "meshes" / "bunny_closed.obj"
    closed.parent.mkdir(parents=True)
    shutil.copyfile(_ref("meshes/bunny_closed.obj"), closed)
    assert _run(data, mirror.url, "--scene", "bunny") == 0
    out = capsys.readouterr().out
    assert "wrong checksum" in out
    entry = next(e for e in df.FILES if e.path == "benchmark_scenes/bunny/bunny_colored.ply")
    assert df.sha256_file(target) == entry.sha256
    assert "meshes/bunny_closed.obj: present, checksum ok" in out

    # A manual file with the wrong content is reported, and left for the user to fix.
    closed.write_bytes(b"v 0 0 0\n")
    assert _run(data, mirror.url, "--scene", "bunny") == 1
    assert "bunny_closed.obj" in capsys.readouterr().err
    assert closed.read_bytes() == b"v 0 0 0\n"


def test_network_failure_is_reported(tmp_path: Path, capsys):
    with socket.socket() as s:  # a port on which nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = _run(tmp_path / "data", f"http://127.0.0.1:{port}", "--scene", "hand", "--timeout", "5")
    assert rc == 1
    err = capsys.readouterr().err
    assert "network error" in err and f"127.0.0.1:{port}" in err
    assert not any((tmp_path / "data").rglob("*.ply"))


def test_usage_errors(tmp_path: Path, capsys):
    assert df.fetch_main(["--data-dir", str(tmp_path), "--scene", "teapot"]) == 2
    assert "unknown --scene teapot" in capsys.readouterr().err
    assert df.fetch_main(["--list", "--scene", "spot"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert len(listed) == sum(e.scene == "spot" for e in df.FILES)


def test_strip_face_normals():
    src = b"# c\nv 1 2 3\nv 4 5 6\nv 7 8 9\nvn 0 0 1\nf 1//1 2//1 3//1 \n"
    out = df.strip_face_normals(src)
    body = [ln for ln in out.decode().splitlines() if not ln.startswith("#")]
    assert body == ["v 1 2 3", "v 4 5 6", "v 7 8 9", "f 1 2 3"]


def test_generated_pot_is_closed_and_outward():
    import trimesh

    data = df.generate_pot_cylinder()
    pot = next(e for e in df.FILES if e.path == "meshes/pot_cylinder.obj")
    assert hashlib.sha256(data).hexdigest() == pot.sha256
    m = trimesh.load(io.BytesIO(data), file_type="obj", force="mesh")
    assert m.is_watertight and m.volume > 0
    assert abs(m.volume - 3.141592653589793 * 0.11**2 * 0.161) < 0.01 * m.volume
