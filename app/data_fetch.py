"""``tsvec data fetch``: download the benchmark scenes and meshes from their public sources.

The data stays out of the repository. This command puts it into a data directory laid out like
``../shared``::

    DATA_DIR/benchmark_scenes/<scene>/<scene>_colored.ply ...   (point TSVEC_DATA_DIR here)
    DATA_DIR/meshes/<mesh>.obj                                  (point TSVEC_MESH_DIR here)

Every file is listed in :data:`FILES` with its source URL (pinned to a git commit) and the
sha256 of the file as it must end up on disk. Four kinds of entry:

* ``download``: the upstream bytes are the file; their sha256 is checked.
* ``derived``: the upstream bytes are checked against ``source_sha256``, then a documented,
  deterministic transformation is applied and the result is checked against ``sha256``.
* ``generated``: made locally (CC0 primitives, no download); checked against ``sha256``. A
  different numpy/trimesh may round a last digit differently: then a warning, not an error.
* ``manual``: the reference file came out of a processing step that cannot be rerun here (an
  external tool, or an upstream file we never had the bytes of). It is not fetched; if a copy is
  already in place it is verified.

The pig mesh used for local reproduction (``restricted/pig_poisson_40k.obj``) is derived from a
model that is not freely licensed: it is neither listed nor fetched.

Downloads are written atomically (temporary file in the target folder, fsync, rename), files
already present with the right checksum are skipped, and every failure (network, HTTP status,
checksum, size) is reported with its URL and makes the exit code 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import sys
import tempfile
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path
from urllib.parse import urlsplit

DEFAULT_BASE_URL = "https://raw.githubusercontent.com"
from app import defaults  # noqa: E402  (the studio data folder is its default)

DEFAULT_DATA_DIR = defaults.STUDIO_DATA_DIR

_TSVEC = "JonasPflaume/tsvec/494cf536b7761eef755443e49fedf0618e57e3ac/ergodic_dataset"
_BUNNY = "alecjacobson/common-3d-test-models/8a4f8642acaf43f9cd7b67858a1502e1055ef202/data"
_ODED = "odedstein/meshes/835213277571d625722d25880c9c3010c6f45a5a/objects"
_YCB = "RobotLocomotion/models/4723170e1c8ee8bc59c342bb5c491ab8f263f1fb/ycb/meshes"

TIMEOUT_S = 60.0
_CHUNK = 1 << 16


@dataclasses.dataclass(frozen=True)
class DataFile:
    """One file of the data directory.

    Attributes:
        path: relative to the data directory (``benchmark_scenes/...`` or ``meshes/...``).
        scene: the benchmark scene it belongs to (for ``--scene``).
        kind: ``download`` | ``derived`` | ``generated`` | ``manual`` (module docstring).
        sha256: of the file as written to ``path``.
        size: its size in bytes.
        url: the public source (``None`` for ``generated``).
        source_sha256: for ``derived``: sha256 of the upstream bytes before the transformation.
        note: licence / provenance in one line (printed by ``--list``).
    """

    path: str
    scene: str
    kind: str
    sha256: str
    size: int
    url: str | None = None
    source_sha256: str | None = None
    note: str = ""


# path under ergodic_dataset/, size in bytes, sha256 (of our byte-identical copies)
_SCENE_TABLE: tuple[tuple[str, int, str], ...] = (
    (
        "bunny/bunny.obj",
        2408417,
        "1eb35d1e21ce99e5ce911353b6be278990713448dd9e8f5c9387f9de39b32205",
    ),
    ("bunny/bunny.ply", 350004, "beeca025a22fc02dec987424a8c76c40217f74b5ce1efba1a6bceae9786a26c7"),
    (
        "bunny/bunny_colored.ply",
        408377,
        "3490986ba2065d9261a9ee8a231b38e607c7da6381fcb1524cf5116133acb8b3",
    ),
    (
        "cylinder/cylinder.ply",
        823337,
        "afca64aeecd7743a9caded6df2452ccdeffbfb858e8124139147ccdc96be0a40",
    ),
    (
        "cylinder/cylinder2.ply",
        168944,
        "f9cf9f1b7e4f18231eb7c4d093388244da9da188da4c21f38389c3aca4626f53",
    ),
    (
        "cylinder/cylinder_colored.ply",
        823337,
        "f446a1449135737d069e66cb0de250ecda1f068705f17c6d85c52ea11f57063f",
    ),
    ("hand/hand.ply", 351540, "d640537a78c09493ac9776713fa42b399f77f8eee7d1ad0ce9f48d9d65baae18"),
    (
        "hand/hand_colored.ply",
        287669,
        "139bd955b90e99b5d8f9e606c652065cc818f23f824502b11f8b62d679dcf82f",
    ),
    (
        "mustardbottle/mustardbottle.ply",
        350692,
        "169f319727248bf66d9bd188bdd90785c07e1622df6994659b2607fbfb4c5a8c",
    ),
    (
        "mustardbottle/mustardbottle_colored.ply",
        394570,
        "82b1b265cd93b73f2dd1a7b1f16d958f645a86cb40ede80d014df68f4dc9cc06",
    ),
    ("pig/pig.ply", 818105, "bdaf2238081bdea53d4b5e0fbd139b492a97193909f9cd7e362341040d2bde0f"),
    (
        "pig/pig_colored.ply",
        818105,
        "5591dbc2f458dc78d1a0c5a69fb9e4f39197e1c2ffa1e0cfe2905693661e46cd",
    ),
    ("spot/spot.obj", 1952270, "5fabbceb4fb27534f0a15077e305b65bf0fcab83f188c90fd71a9c86f9ca7e3a"),
    ("spot/spot.ply", 817429, "4183f966327c79d9bb3d104d87145e8c0b88c7af2637a3401c0caf7f1e521931"),
    (
        "spot/spot_colored.ply",
        817429,
        "e40f89a0a6a05f6bcfce0ebe898580da0bdf533c7e85bc95541c4d28e6a8fcb1",
    ),
    (
        "torus/torus.obj",
        3227905,
        "34bb77cbd548353a867e6d465e19c078c9e2a92ef8c94703d0b9ef446c759324",
    ),
    ("torus/torus.ply", 816141, "b68993229b43034ab9d58656a9d3ff5e03854885b45e65a1bb2b5e5fa79d9e14"),
    (
        "torus/torus_colored.ply",
        816141,
        "c0d692665a9b551675e2326cfd8ccbde540ad4f41c1d2b1cbbb3c42a87e0fc86",
    ),
)


def _scene(rel: str, size: int, sha: str) -> DataFile:
    return DataFile(
        path=f"benchmark_scenes/{rel}",
        scene=rel.split("/")[0],
        kind="download",
        sha256=sha,
        size=size,
        url=f"{DEFAULT_BASE_URL}/{_TSVEC}/{rel}",
        note="tsvec authors' benchmark data (no licence stated; research use, credit them)",
    )


_SPOT_UPSTREAM_SHA = "5fabbceb4fb27534f0a15077e305b65bf0fcab83f188c90fd71a9c86f9ca7e3a"

#: Every file ``tsvec data fetch`` knows, with the sha256 of our reference copies.
FILES: tuple[DataFile, ...] = (
    # --- benchmark scenes: byte copies of the tsvec repository's ergodic_dataset/ -----------
    *(_scene(*row) for row in _SCENE_TABLE),
    # --- SDF meshes, in the frame of the matching cloud -------------------------------------
    DataFile(
        "meshes/bunny.obj", "bunny", "download",
        "1eb35d1e21ce99e5ce911353b6be278990713448dd9e8f5c9387f9de39b32205", 2408417,
        url=f"{DEFAULT_BASE_URL}/{_BUNNY}/stanford-bunny.obj",
        note="Stanford Bunny; Stanford 3D Scanning Repository terms (research use, credit)",
    ),
    DataFile(
        "meshes/bunny_closed.obj", "bunny", "manual",
        "65e9722e83f5cc53a765ac760e44cc674af20a6638fa03a8145ec25d510e2052", 2364813,
        url=f"{DEFAULT_BASE_URL}/{_BUNNY}/stanford-bunny.obj",
        note="bunny.obj with holes closed by MeshLab meshing_close_holes(maxholesize=1000)",
    ),
    DataFile(
        "meshes/spot.obj", "spot", "derived",
        "ac207e164140a210c849b80a6f9f6651b703d3f7884350291170337f8fe82602", 748266,
        url=f"{DEFAULT_BASE_URL}/{_ODED}/spot/spot.obj",
        source_sha256=_SPOT_UPSTREAM_SHA,
        note="Spot (Keenan Crane) remeshed by Oded Stein, public domain; face normals dropped",
    ),
    DataFile(
        "meshes/hand_closed.obj", "hand", "download",
        "cb2fb353cca21db7b9dcdef96e3fc01dc42489c24b69c64c1ea0a0741d16edc4", 724917,
        url=f"{DEFAULT_BASE_URL}/{_ODED}/hand/hand_closed.obj",
        note="hand from SMPL (Max Planck Society e.V.) via odedstein/meshes, CC BY 4.0",
    ),
    DataFile(
        "meshes/mustard_bottle.obj", "mustardbottle", "manual",
        "bba03fa039d08052ef3c58258be1af5d8c279a7ee28599d66e664e5ba8a6dc35", 518796,
        url=f"{DEFAULT_BASE_URL}/{_YCB}/006_mustard_bottle_textured.obj",
        note="YCB 006_mustard_bottle google_16k, CC BY 4.0; UVs dropped, slivers removed, shifted",
    ),
    DataFile(
        "meshes/torus.obj", "torus", "generated",
        "aaed76fcf342226d138a99f5d93e5b8bb49f6af26145bed438cb15f1ae62a7b1", 1545413,
        note="trimesh torus R=1 r=0.25 (240 x 92), axis +Y, CC0",
    ),
    DataFile(
        "meshes/pot_cylinder.obj", "cylinder", "generated",
        "2bfef071a8190e84adad192e0ae8a435cd20f79ceede61a083f84ade6bad7fd5", 1445745,
        note="closed cylinder r=0.11 m h=0.161 m (192 x 48, 30 cap rings), axis +Y, CC0",
    ),
)  # fmt: skip

SCENES: tuple[str, ...] = tuple(sorted({f.scene for f in FILES}))


class FetchError(RuntimeError):
    """A file could not be fetched or verified (the message names the file and the URL)."""


# --- transformations and generators (deterministic; their output is checked by sha256) --------

_SPOT_HEADER = (
    "# Spot (Keenan Crane, public domain) as remeshed in odedstein/meshes objects/spot/spot.obj"
    " (public domain).\n"
    "# Same vertex lines (verbatim) and faces as that file (= tsvec ergodic_dataset/spot/spot.obj);"
    " only the per-face normals were dropped.\n"
)


def strip_face_normals(data: bytes) -> bytes:
    """OBJ without normals: keep ``v`` lines verbatim, drop ``vn``, ``f a//n`` -> ``f a``.

    This is how ``meshes/spot.obj`` was made from the upstream file (with trimesh the per-face
    normals would split the mesh into loose triangles).
    """
    out = [_SPOT_HEADER.encode()]
    for line in data.splitlines():
        if line.startswith(b"v "):
            out.append(line + b"\n")
        elif line.startswith(b"f "):
            out.append(b"f " + b" ".join(t.split(b"/")[0] for t in line.split()[1:]) + b"\n")
    return b"".join(out)


def _fmt(x: float) -> str:
    s = f"{x:.7g}"
    return "0" if s == "-0" else s


def _obj_bytes(header: str, vertices, faces) -> bytes:
    lines = [header]
    lines += [f"v {_fmt(a)} {_fmt(b)} {_fmt(c)}\n" for a, b, c in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces]
    return "".join(lines).encode()


def generate_torus() -> bytes:
    """Benchmark torus: R = 1, r = 0.25, 240 x 92 sections, rotated -90 deg about x (axis +Y)."""
    import numpy as np
    import trimesh

    m = trimesh.creation.torus(
        major_radius=1.0, minor_radius=0.25, major_sections=240, minor_sections=92
    )
    rot = trimesh.transformations.rotation_matrix(-np.pi / 2, [1.0, 0.0, 0.0])
    header = (
        "# Generated: trimesh.creation.torus(major_radius=1.0, minor_radius=0.25,"
        " major_sections=240, minor_sections=92),\n"
        "# rotated -90 deg about X so the symmetry axis is +Y"
        " (matches the tsvec torus frame). CC0.\n"
    )
    return _obj_bytes(header, trimesh.transform_points(m.vertices, rot), m.faces)


def generate_pot_cylinder() -> bytes:
    """Closed cylinder for the cooking pot: radius 0.11 m, height 0.161 m, axis +Y, centred.

    Side: 49 rings of 192 vertices (y from -h/2 to h/2), two triangles per quad. Caps: 29 inner
    rings with radii R (30 - i) / 30 and a centre vertex, top then bottom; the bottom cap's faces
    are the top's reversed so that all normals point outward.
    """
    import numpy as np

    radius, height, n_seg, n_rows, n_rings = 0.11, 0.161, 192, 48, 30
    th = 2.0 * np.pi * np.arange(n_seg) / n_seg
    cos, sin = np.cos(th), np.sin(th)

    def ring(r: float, y: float) -> list[tuple[float, float, float]]:
        return [(r * cos[k], y, r * sin[k]) for k in range(n_seg)]

    verts: list[tuple[float, float, float]] = []
    for j in range(n_rows + 1):
        verts += ring(radius, -height / 2 + height * j / n_rows)
    faces: list[tuple[int, int, int]] = []
    for j in range(n_rows):
        a, b = j * n_seg, (j + 1) * n_seg
        faces += [(a + k, b + k, a + (k + 1) % n_seg) for k in range(n_seg)]
        faces += [(a + (k + 1) % n_seg, b + k, b + (k + 1) % n_seg) for k in range(n_seg)]

    def cap(rim: int, y: float, flip: bool) -> None:
        rings = [rim]
        for i in range(1, n_rings):
            rings.append(len(verts))
            verts.extend(ring(radius * (n_rings - i) / n_rings, y))
        centre = len(verts)
        verts.append((0.0, y, 0.0))
        fs: list[tuple[int, int, int]] = []
        for o, n in zip(rings[:-1], rings[1:], strict=True):
            fs += [(n + k, o + (k + 1) % n_seg, o + k) for k in range(n_seg)]
            fs += [(n + k, n + (k + 1) % n_seg, o + (k + 1) % n_seg) for k in range(n_seg)]
        last = rings[-1]
        fs += [(centre, last + (k + 1) % n_seg, last + k) for k in range(n_seg)]
        faces.extend([(c, b, a) for a, b, c in fs] if flip else fs)

    cap(n_rows * n_seg, height / 2, flip=False)
    cap(0, -height / 2, flip=True)
    header = (
        "# Generated closed cylinder standing in for the real-world cooking pot: radius 0.11 m,"
        " height 0.161 m\n"
        "# (tsvec cylinder point cloud extents; paper says 22 cm x 16 cm), axis +Y, centred at the"
        " origin.\n"
        "# Grid: 192 segments around, 48 rows on the side, 30 concentric rings per cap. CC0.\n"
    )
    return _obj_bytes(header, verts, faces)


TRANSFORMS: dict[str, Callable[[bytes], bytes]] = {"meshes/spot.obj": strip_face_normals}
GENERATORS: dict[str, Callable[[], bytes]] = {
    "meshes/torus.obj": generate_torus,
    "meshes/pot_cylinder.obj": generate_pot_cylinder,
}


# --- download, verify, write ---------------------------------------------------------------------


def source_url(entry: DataFile, base_url: str | None = None) -> str:
    """The URL to fetch ``entry`` from; ``base_url`` replaces scheme and host (a mirror)."""
    if entry.url is None:
        raise ValueError(f"{entry.path} has no source URL (kind {entry.kind})")
    if not base_url:
        return entry.url
    return base_url.rstrip("/") + urlsplit(entry.url).path


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def download(url: str, max_bytes: int, timeout: float = TIMEOUT_S) -> bytes:
    """GET ``url`` into memory (the files are a few MB); refuse more than ``max_bytes``."""
    req = urllib.request.Request(url, headers={"User-Agent": "tsvec-data-fetch"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            chunks, n = [], 0
            while chunk := resp.read(_CHUNK):
                n += len(chunk)
                if n > max_bytes:
                    raise FetchError(f"{url}: more than the expected {max_bytes} bytes")
                chunks.append(chunk)
    except urllib.error.HTTPError as e:
        raise FetchError(f"{url}: HTTP {e.code} {e.reason}") from e
    except urllib.error.URLError as e:
        raise FetchError(f"{url}: network error: {e.reason}") from e
    except (TimeoutError, OSError) as e:
        raise FetchError(f"{url}: network error: {e}") from e
    return b"".join(chunks)


def write_atomic(dest: Path, data: bytes) -> None:
    """Write ``data`` so that ``dest`` is always either the old file or the complete new one."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _check(data: bytes, want: str, what: str) -> None:
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        raise FetchError(f"{what}: checksum mismatch (sha256 {got}, expected {want})")


def fetch_one(
    entry: DataFile,
    root: Path,
    base_url: str | None = None,
    force: bool = False,
    timeout: float = TIMEOUT_S,
) -> tuple[str, str]:
    """Make ``root / entry.path`` hold the verified file.

    Returns:
        ``(status, message)``; status is ``ok`` (already there), ``fetched``, ``warning``
        (generated with different bytes) or ``skipped`` (manual entry, absent).

    Raises:
        FetchError: download failed, or a checksum/size did not match (nothing is written).
    """
    dest = root / entry.path
    if not dest.resolve().is_relative_to(root.resolve()):  # the table is constant; belt and braces
        raise FetchError(f"{entry.path}: outside the data directory")
    if dest.is_file() and not force:
        if sha256_file(dest) == entry.sha256:
            return "ok", "present, checksum ok"
        if entry.kind == "manual":
            raise FetchError(
                f"{dest}: checksum mismatch with the reference (sha256 {entry.sha256})"
            )
        prefix = "present with a wrong checksum; "
    else:
        prefix = ""

    if entry.kind == "manual":
        return "skipped", f"not fetched: made by a step tsvec cannot rerun ({entry.note})"
    if entry.kind == "generated":
        data = GENERATORS[entry.path]()
        write_atomic(dest, data)
        if hashlib.sha256(data).hexdigest() != entry.sha256:
            return "warning", (
                prefix
                + "generated, but the bytes differ from the reference (another numpy/trimesh "
                "rounds differently); the geometry parameters are the documented ones"
            )
        return "fetched", prefix + "generated, checksum ok"

    url = source_url(entry, base_url)
    if entry.kind == "derived":
        assert entry.source_sha256 is not None
        raw = download(url, max_bytes=16 * entry.size + (1 << 20), timeout=timeout)
        _check(raw, entry.source_sha256, f"{entry.path} (upstream {url})")
        data = TRANSFORMS[entry.path](raw)
        _check(data, entry.sha256, f"{entry.path} (after transformation of {url})")
    else:
        data = download(url, max_bytes=entry.size, timeout=timeout)
        _check(data, entry.sha256, f"{entry.path} ({url})")
    write_atomic(dest, data)
    return "fetched", prefix + f"downloaded {len(data) / 1e6:.1f} MB, checksum ok"


def select(scenes: Sequence[str] | None) -> list[DataFile]:
    if not scenes:
        return list(FILES)
    unknown = sorted(set(scenes) - set(SCENES))
    if unknown:
        raise ValueError(f"unknown --scene {', '.join(unknown)}; choose from {', '.join(SCENES)}")
    return [f for f in FILES if f.scene in scenes]


# --- command line --------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from app.cli import DefaultsHelpFormatter, OneLineParser

    p = OneLineParser(
        prog="tsvec data fetch",
        description=(
            "Download the benchmark scenes (tsvec ergodic_dataset) and the SDF meshes from their "
            "public sources, pinned to git commits, verify each file's sha256 and write it into "
            "DATA_DIR/benchmark_scenes and DATA_DIR/meshes. Files already present and verified "
            "are skipped. See docs/data.md for sources and licences."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--data-dir",
        default=str(defaults.studio_data_dir()),
        help="data directory (the same as `tsvec serve --data-dir`) [env TSVEC_STUDIO_DATA_DIR]",
    )
    p.add_argument(
        "--base-url",
        default=os.environ.get("TSVEC_DATA_BASE_URL") or None,
        help=f"fetch from this mirror instead of {DEFAULT_BASE_URL} (the default); the file's "
        "URL path is appended unchanged [env TSVEC_DATA_BASE_URL]",
    )
    p.add_argument(
        "--scene",
        action="append",
        metavar="NAME",
        help="only these scenes' files (repeatable, or comma-separated; default: all); "
        f"names: {', '.join(SCENES)}",
    )
    p.add_argument("--force", action="store_true", help="fetch again even if a file verifies")
    p.add_argument("--list", action="store_true", help="print the file table and exit")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S, help="seconds per request")
    return p


def fetch_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tsvec data fetch``; returns the exit code (0 ok, 1 failures, 2 usage)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        scenes = [n.strip() for item in args.scene or () for n in item.split(",") if n.strip()]
        # `bench:NAME` as everywhere else a benchmark scene is named (app/scenes.py).
        scenes = [
            n.split(":", 1)[1] if n.startswith(("bench:", "benchmark:")) else n for n in scenes
        ]
        entries = select(scenes or None)
    except ValueError as e:
        print(f"tsvec data fetch: {e}", file=sys.stderr)
        return 2
    if args.timeout <= 0:
        print("tsvec data fetch: --timeout must be positive", file=sys.stderr)
        return 2
    if args.list:
        for f in entries:
            print(f"{f.path}\t{f.kind}\t{f.size}\t{f.sha256}\t{f.url or '-'}\t{f.note}")
        return 0

    root = Path(args.data_dir).expanduser().resolve()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"tsvec data fetch: cannot create --data-dir {root}: {e}", file=sys.stderr)
        return 1
    src = args.base_url or DEFAULT_BASE_URL
    print(f"tsvec data fetch: {len(entries)} files into {root} (from {src})", flush=True)

    counts: dict[str, int] = {}
    failures: list[str] = []
    for entry in entries:
        try:
            status, msg = fetch_one(entry, root, args.base_url, args.force, args.timeout)
        except FetchError as e:
            status, msg = "FAILED", str(e)
            failures.append(str(e))
        except OSError as e:  # disk full, permissions: name the file, keep going
            status, msg = "FAILED", f"{root / entry.path}: cannot write: {e}"
            failures.append(msg)
        counts[status] = counts.get(status, 0) + 1
        print(f"  {status:8s} {entry.path}: {msg}", flush=True)

    print(
        "tsvec data fetch: "
        + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        + f"\n  use: TSVEC_DATA_DIR={root / 'benchmark_scenes'} TSVEC_MESH_DIR={root / 'meshes'}"
    )
    if counts.get("skipped"):
        print(
            "  skipped files are optional: a benchmark scene without its mesh is prepared from "
            "the cloud alone (see docs/data.md)."
        )
    print(
        "  not provided: the pig SDF mesh (derived from a model that is not freely licensed); "
        "the pig scene runs from its point cloud."
    )
    if failures:
        print(f"tsvec data fetch: {len(failures)} file(s) failed:", file=sys.stderr)
        for msg in failures:
            print(f"  {msg}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # python -m app.data_fetch
    sys.exit(fetch_main())
