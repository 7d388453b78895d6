"""Scene preparation in a child process, so that it can be cancelled (and bounded).

The expensive part of loading a scene — sampling the surface, the robust Laplacian, the
eigenbasis and the neighbour grid — has no cancellation points inside the core; in the worker
thread a newer Load (or shutdown) had to wait for it, and its GIL-bound parts slowed the whole
server. Here it runs in a child process that fills the core's on-disk cache (``cache_dir``)
and is killed when the job is cancelled, runs past ``timeout_s`` or needs more than
``memory_mb``. The worker then runs the same :func:`app.studio.jobs.load_scene`, which finds
everything in the cache (a second or two), so the result is exactly what an in-process load
gives.

    python -m app.studio.prepare_child ARGS.json     (exit 0; 3 = refused, message on stderr)
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # the child: limit its memory before the heavy imports
    from app.studio.child_limits import limit_self

    limit_self("TSVEC_PREPARE_MEMORY_MB", 8192)

import dataclasses  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from tsvec_core import TsvecInputError  # noqa: E402

_REFUSED = 3


class Cancelled(Exception):
    """The preparation was cancelled (the child was killed)."""


def prepare_in_child(
    source: Any,
    scene_config: Any,
    cache_dir: Path,
    *,
    cancelled: Callable[[], bool],
    timeout_s: float = 1800.0,
    memory_mb: float = 8192.0,
) -> None:
    """Run the scene preparation of ``source`` in a child process that fills ``cache_dir``.

    Raises :class:`Cancelled` when ``cancelled()`` turns true (the child is killed at once),
    TsvecInputError for a refused input, a time-out or running out of memory."""
    fields = dataclasses.asdict(source)
    args = {
        "source": {k: (str(v) if isinstance(v, Path) else v) for k, v in fields.items()},
        "scene_config": dataclasses.asdict(scene_config),
        "cache_dir": str(cache_dir),
    }
    env = dict(
        os.environ,
        OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"),
        JAX_PLATFORMS="cpu",
        TSVEC_PREPARE_MEMORY_MB=str(float(memory_mb)),
    )
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(args, f)
        args_path = f.name
    try:
        with tempfile.TemporaryFile() as errf:
            proc = subprocess.Popen(
                [sys.executable, "-m", "app.studio.prepare_child", args_path],
                stdout=subprocess.DEVNULL,
                stderr=errf,
                env=env,
                cwd=str(Path(__file__).resolve().parents[2]),
            )
            t0 = time.monotonic()
            while proc.poll() is None:
                stop = cancelled()
                late = time.monotonic() - t0 > timeout_s
                if stop or late:
                    proc.kill()
                    proc.wait()
                    if stop:
                        raise Cancelled()
                    raise TsvecInputError(
                        f"preparing '{source.label}' took more than {timeout_s:g} s: use fewer "
                        "points or eigenfunctions (Scene → Preparation)"
                    )
                time.sleep(0.1)
            errf.seek(0)
            err = errf.read()[-4000:].decode(errors="replace").strip()
    finally:
        os.unlink(args_path)
    if proc.returncode == 0:
        return
    last = err.splitlines()[-1] if err else ""
    if proc.returncode == _REFUSED and last:
        raise TsvecInputError(last)
    if "MemoryError" in err or proc.returncode in (-9, 137):
        raise TsvecInputError(
            f"preparing '{source.label}' needs more than {memory_mb:g} MB: use fewer points or "
            "eigenfunctions (Scene → Preparation)"
        )
    raise TsvecInputError(
        f"preparing '{source.label}' failed in its child process (exit {proc.returncode}: "
        f"{last[:120]})"
    )


class _Ctx:
    """What load_scene needs from a job context, for the child (nothing to report to)."""

    cancelled = False
    job_id = 0

    def progress(self, *a: Any, **k: Any) -> None:
        pass

    def check_cancelled(self) -> None:
        pass


def main(argv: list[str]) -> int:
    from tsvec_core import SceneConfig

    from .catalog import SceneSource
    from .jobs import load_scene

    args = json.loads(Path(argv[0]).read_text())
    src = dict(args["source"])
    src["path"] = Path(src["path"]) if src.get("path") else None
    try:
        load_scene(
            _Ctx(),
            SceneSource(**src),
            generation=0,
            scene_config=SceneConfig(**args["scene_config"]),
            cache_dir=Path(args["cache_dir"]),
        )
    except TsvecInputError as e:
        print(str(e).replace("\n", " "), file=sys.stderr)
        return _REFUSED
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
