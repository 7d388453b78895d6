"""Parse an uploaded mesh / colored cloud in a child process: bounded time and memory, killable.

Why a process and not a thread: parsing (trimesh, our PLY reader) is CPU-bound Python that
holds the GIL, so in any thread of the server it starves viser's event loop (issue 14: page
requests stalled for ~70 s and websockets were dropped while a large upload was read). A child
process leaves the server responsive, can be given a memory limit (``RLIMIT_AS``) and a time
limit, and is killed when either is exceeded or the parse is cancelled.

The child writes what it parsed to ``<upload>.parsed.npz`` (plain arrays, read back with
``allow_pickle=False``): the scene job then uses those arrays instead of parsing the file again.

    python -m app.studio.parse_child UPLOAD OUT.npz      (exit 0; 3 = refused, message on stderr)
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # the child: limit its memory before the heavy imports
    from app.studio.child_limits import limit_self

    limit_self("TSVEC_PARSE_MEMORY_MB", 3072)

import subprocess  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from tsvec_core import TsvecInputError  # noqa: E402

PARSED_SUFFIX = ".parsed.npz"
_REFUSED = 3  # exit code: TsvecInputError (message on stderr's last line)


def parsed_path(upload: Path) -> Path:
    return Path(upload).with_name(Path(upload).name + PARSED_SUFFIX)


def parse_in_child(
    path: Path,
    *,
    shown: str,
    timeout_s: float = 120.0,
    memory_mb: float = 3072.0,
    cancelled: threading.Event | None = None,
) -> Path:
    """Parse ``path`` in a child process; returns the ``.parsed.npz`` it wrote.

    Raises TsvecInputError naming ``shown`` (never the server's path) when the file is refused,
    takes longer than ``timeout_s``, needs more than ``memory_mb`` or ``cancelled`` is set.
    """
    out = parsed_path(path)
    env = dict(
        os.environ,
        OPENBLAS_NUM_THREADS="1",
        JAX_PLATFORMS="cpu",
        TSVEC_PARSE_MEMORY_MB=str(float(memory_mb)),
    )
    import tempfile

    with tempfile.TemporaryFile() as errf:  # a file, not a pipe: a chatty child never blocks
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.studio.parse_child", str(path), str(out)],
            stdout=subprocess.DEVNULL,
            stderr=errf,
            env=env,
            cwd=str(Path(__file__).resolve().parents[2]),
        )
        t0 = time.monotonic()
        why = None
        while proc.poll() is None:
            if time.monotonic() - t0 > timeout_s:
                why = f"took more than {timeout_s:g} s to read: decimate it"
            elif cancelled is not None and cancelled.is_set():
                why = "reading it was cancelled"
            if why:
                proc.kill()
                proc.wait()
                out.unlink(missing_ok=True)
                raise TsvecInputError(f"{shown}: {why}")
            time.sleep(0.05)
        errf.seek(0)
        err = errf.read()[-4000:].decode(errors="replace").strip()
    if proc.returncode == 0 and out.is_file():
        return out
    out.unlink(missing_ok=True)
    last = err.splitlines()[-1] if err else ""
    if proc.returncode == _REFUSED and last:
        msg = last.replace(str(path), shown).replace(path.name, shown)
        raise TsvecInputError(msg if shown in msg else f"{shown}: {msg}")
    if "MemoryError" in err or proc.returncode in (-9, 137):
        raise TsvecInputError(f"{shown}: needs more than {memory_mb:g} MB to read: decimate it")
    raise TsvecInputError(
        f"{shown}: cannot read the file (parser exited with {proc.returncode}: {last[:120]})"
    )


def load_parsed(path: Path) -> tuple[Any, Any]:
    """``(mesh, None)`` or ``(None, cloud)`` from a ``.parsed.npz`` written by the child."""
    import trimesh

    from tsvec_core import ColoredCloud

    with np.load(path, allow_pickle=False) as z:
        kind = str(z["kind"])
        if kind == "mesh":
            return trimesh.Trimesh(z["vertices"], z["faces"], process=False), None
        normals = z["normals"] if "normals" in z.files else None
        return None, ColoredCloud(points=z["points"], normals=normals, roi=z["roi"])


def load_upload(path: Path) -> tuple[Any, Any]:
    """An upload's geometry: from its ``.parsed.npz`` when the child wrote one, else parsed."""
    pp = parsed_path(path)
    if pp.is_file():
        try:
            return load_parsed(pp)
        except (OSError, KeyError, ValueError):
            pp.unlink(missing_ok=True)  # damaged: parse the file itself
    from tsvec_core import load_any

    return load_any(path)


def main(argv: list[str]) -> int:
    from tsvec_core import load_any

    src, out = Path(argv[0]), Path(argv[1])
    try:
        mesh, cloud = load_any(src)
    except TsvecInputError as e:
        print(str(e).replace("\n", " "), file=sys.stderr)
        return _REFUSED
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as f:
        if mesh is not None:
            np.savez(f, kind=np.asarray("mesh"), vertices=np.asarray(mesh.vertices),
                     faces=np.asarray(mesh.faces))  # fmt: skip
        else:
            arrays = dict(kind=np.asarray("cloud"), points=cloud.points, roi=cloud.roi)
            if cloud.normals is not None:
                arrays["normals"] = cloud.normals
            np.savez(f, **arrays)
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
