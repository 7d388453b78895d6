"""The defaults that ``tsvec plan``, ``tsvec serve`` (the studio) and ``tsvec bench`` share.

One place, so that the CLI and the studio plan the same problem when nobody chooses anything
and reuse each other's caches: a scene prepared in the studio (eigenbasis, neural SDF, compiled
optimiser) is found by ``tsvec plan`` instead of being prepared again, and the other way round.

* method and settings preset: ``tsvec`` with the ``fast`` preset (what a 2-core CPU plans in
  about a minute; ``paper`` is the paper's settings);
* SDF evaluation: :data:`SDF_EVAL` (the neural SDF's tricubic grid fit, cheaper per waypoint
  than the network itself);
* horizon T: :data:`STEPS` of the preset (the paper's 200; 100 for the fast preset);
* cache folder: ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec`` (scene bases and SDFs), with the
  persistent XLA compilation cache in its ``jax/`` folder unless ``$TSVEC_JAX_CACHE`` says
  otherwise, and the planner's compiled executables (``tsvec plan`` and ``tsvec serve`` load
  them without tracing: :func:`enable_executable_cache`) in its ``executables/`` folder unless
  ``$TSVEC_EXECUTABLE_CACHE`` names another (``0``: off), and the native CPU kernels built
  from their C++ source in its ``native/`` folder (:func:`enable_native_cache`);
* the studio's working folder (uploads, results, status.json): ``$TSVEC_STUDIO_DATA_DIR`` or
  ``~/.local/share/tsvec``.

The benchmark data folders are resolved in :mod:`app.scenes`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

#: Method planned when none is chosen.
METHOD = "tsvec"
#: Settings presets of :class:`tsvec_core.PlanConfig` and the one used when none is chosen.
PRESETS = ("fast", "paper")
PRESET = "fast"
#: How planning evaluates the neural SDF (``tsvec_core.make_problem``'s ``sdf_eval``, one of
#: ``tsvec_core.SDF_EVALS``): the grid fit, 5-7x cheaper per waypoint than the network.
SDF_EVAL = "grid"
#: Horizon T (waypoints) of each preset: the paper's 200, halved for the fast preset.
STEPS: dict[str, int] = {"fast": 100, "paper": 200}
#: The studio's working folder when neither ``--data-dir`` nor the environment names one.
STUDIO_DATA_DIR = "~/.local/share/tsvec"


def steps(preset: str = PRESET) -> int:
    """Horizon T of a preset."""
    if preset not in STEPS:
        from tsvec_core import TsvecInputError

        raise TsvecInputError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return STEPS[preset]


def plan_config(method: str = METHOD, preset: str = PRESET, **overrides: Any):
    """The :class:`tsvec_core.PlanConfig` of a method under a preset, with overrides."""
    from tsvec_core import PlanConfig, TsvecInputError

    if preset not in PRESETS:
        raise TsvecInputError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return PlanConfig.preset(preset, method, **overrides)


def cache_dir() -> Path:
    """Scene and SDF cache folder: ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``."""
    env = os.environ.get("TSVEC_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "tsvec"


def jax_cache_dir(cache: str | os.PathLike | None = None) -> Path:
    """Persistent XLA compilation cache: ``$TSVEC_JAX_CACHE``, else ``jax/`` in the cache folder
    (``cache`` if given, else :func:`cache_dir`)."""
    env = os.environ.get("TSVEC_JAX_CACHE")
    if env:
        return Path(env).expanduser()
    return (Path(cache).expanduser() if cache is not None else cache_dir()) / "jax"


def studio_data_dir() -> Path:
    """The studio's working folder: ``$TSVEC_STUDIO_DATA_DIR`` or ``~/.local/share/tsvec``."""
    return Path(os.environ.get("TSVEC_STUDIO_DATA_DIR") or STUDIO_DATA_DIR).expanduser()


def enable_jax_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`jax_cache_dir`).

    Returns the folder, or None when this JAX has no such option (then it just compiles).
    """
    folder = Path(path).expanduser() if path is not None else jax_cache_dir()
    try:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(folder))
        # Every program, also those compiled in under a second: a warm start of the studio
        # compiled ~1.4 s of small ones (snapshot terms, metrics, state slices) each time.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    except Exception:  # an old jax without these options: run without the cache
        return None
    return folder


def enable_executable_cache(cache: str | os.PathLike | None = None) -> Path | None:
    """Keep the planner's compiled executables in ``executables/`` of the cache folder (``cache``
    if given, else :func:`cache_dir`), or in ``$TSVEC_EXECUTABLE_CACHE`` (``0``/``off``: none).

    A warm start then loads them instead of tracing and lowering the optimiser (seconds of
    ``tsvec plan``'s and the studio's start-up); results are the same either way. Returns the
    folder, or None when off."""
    from tsvec_core import set_executable_cache

    env = os.environ.get("TSVEC_EXECUTABLE_CACHE", "")
    if env.strip().lower() in ("0", "off", "no", "false"):
        return set_executable_cache(None)
    if env:
        return set_executable_cache(Path(env).expanduser())
    base = Path(cache).expanduser() if cache is not None else cache_dir()
    return set_executable_cache(base / "executables")


def enable_native_cache(cache: str | os.PathLike | None = None) -> Path:
    """Keep the native CPU kernels (``tsvec_core.native_status``: built once per machine from
    their C++ source) in ``native/`` of the cache folder (``cache`` if given, else
    :func:`cache_dir`) instead of a temporary folder. ``$TSVEC_NATIVE=off`` turns them off."""
    from tsvec_core import set_native_cache

    base = Path(cache).expanduser() if cache is not None else cache_dir()
    return set_native_cache(base / "native")


__all__ = [
    "METHOD",
    "PRESET",
    "PRESETS",
    "SDF_EVAL",
    "STEPS",
    "STUDIO_DATA_DIR",
    "cache_dir",
    "enable_executable_cache",
    "enable_jax_cache",
    "enable_native_cache",
    "jax_cache_dir",
    "plan_config",
    "steps",
    "studio_data_dir",
]
