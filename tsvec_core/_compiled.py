"""Jitted functions whose traced programs are kept on disk between processes.

``jax.jit`` with JAX's persistent compilation cache still traces and lowers every function in
every new process before it can look the compiled executable up (about 1.5 s for TSVEC's
chunk and init on a 2-core CPU: most of ``tsvec plan``'s start-up). :func:`cached_jit` keeps
the traced program itself (``jax.export``: StableHLO with its input and output types) in a
folder set by :func:`set_executable_cache` (pickles, trusted as JAX's own cache is), under a
key of everything that determines it, so that a later process lowers the stored program
instead of tracing the Python code; the compile after it finds JAX's persistent cache as
before. The key:

* the jax/jaxlib versions and those of the libraries the traced code calls, the backend and
  its devices, JAX's configuration and ``XLA_FLAGS``;
* the hash of the ``tsvec_core`` sources, C++ kernels included (taken at import), and whether
  the native kernels are in use (:mod:`._native`: a stored program calls them);
* the function's name, and the arguments' pytree structure with its static fields (a static
  callable by its module and qualified name) and every leaf's shape, dtype and weak type.

Anything it cannot key stably (a lambda or a closure as a static field, an unknown leaf type)
and anything that fails (an unreadable, corrupt or stale entry, a full disk, a program that
cannot be exported) falls back to the plain ``jax.jit`` call: the cache changes when the
work is done, not the numbers (tests/test_compiled.py compares the two bit for bit). It is
off until :func:`set_executable_cache` names a folder; the app turns it on for ``tsvec plan``
and ``tsvec serve``.

(Serialised XLA:CPU executables, ``jax.experimental.serialize_executable``, would also skip
the lowering, but with this jaxlib some of them fail to run once loaded: "Function ... not
found". An exported program is compiled the ordinary way.)
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import pickle
import platform
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ._devices import particle_mesh
from ._native import KERNELS, native_available

#: Bump when the entry format or the key changes meaning.
_FORMAT = 1
#: Configuration options that do not change an executable (caching, logging, debugging output).
_CONFIG_IGNORED = re.compile(r"cache|log|explain|traceback|pprint|dump|persistent|verbose")

_folder: Path | None = None
_lock = threading.Lock()


def set_executable_cache(folder: str | os.PathLike | None) -> Path | None:
    """Keep compiled executables of the planner in ``folder`` (None: off, the default).

    Returns the folder. Entries are written atomically; any entry that cannot be used is
    ignored (and replaced by the next compile of its key)."""
    global _folder
    _folder = None if folder is None else Path(folder).expanduser()
    return _folder


def executable_cache() -> Path | None:
    """The folder of :func:`set_executable_cache`, or None when the cache is off."""
    return _folder


class _Uncacheable(Exception):
    """Arguments the cache cannot key stably: the call takes the plain jit path."""


def _source_hash() -> str:
    """sha256 of every ``.py`` and ``.cc`` file of the package (a code change is a new key)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted([*root.rglob("*.py"), *root.rglob("*.cc")]):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


# At import, not at first use: a source edited while this process runs must not label the
# executables this process traces from the old code.
_SOURCE = _source_hash()


def _versions() -> dict[str, str]:
    import jaxlib

    out = {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "numpy": np.__version__}
    for name in ("jaxlie", "jax_dataclasses", "optax", "ml_dtypes"):
        try:
            from importlib.metadata import version

            out[name] = version(name)
        except Exception:
            out[name] = "?"
    return out


@functools.cache
def _environment() -> str:
    """The part of the key that is the same for every function in this process."""
    backend = jax.devices()[0].client
    config = {
        k: repr(v) for k, v in sorted(jax.config.values.items()) if not _CONFIG_IGNORED.search(k)
    }
    # An option holding an object shows its address, different in every process: the key would
    # never match again, so such an option turns the cache off for this process.
    if any(" at 0x" in v for v in config.values()):
        raise _Uncacheable("a JAX option without a stable value")
    return json.dumps(
        {
            "format": _FORMAT,
            "source": _SOURCE,
            "versions": _versions(),
            "backend": [backend.platform, backend.platform_version],
            "devices": [d.device_kind for d in jax.devices()],
            "machine": platform.machine(),
            "config": config,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            # Programs traced with the native kernels call them; without, they must not be found.
            "native": native_available(),
        },
        sort_keys=True,
    )


def _stable(value: Any) -> str:
    """A text for a static pytree field that is the same in every process."""
    if value is None or isinstance(value, bool | int | float | str):
        return repr(value)
    if isinstance(value, tuple | list):
        return f"{type(value).__name__}({','.join(_stable(v) for v in value)})"
    if isinstance(value, np.dtype):
        return f"dtype({value})"
    if isinstance(value, functools.partial):
        kw = ",".join(f"{k}={_stable(v)}" for k, v in sorted(value.keywords.items()))
        return f"partial({_stable(value.func)},{_stable(value.args)},{kw})"
    if isinstance(value, type) or callable(value):
        module, name = getattr(value, "__module__", None), getattr(value, "__qualname__", "")
        if module and name and "<" not in name:  # not a lambda, closure or local class
            return f"{module}.{name}"
    raise _Uncacheable(type(value).__name__)


def _structure(treedef) -> str:
    """The pytree structure with its static fields, stable across processes."""
    data = treedef.node_data()
    children = ",".join(_structure(c) for c in treedef.children())
    if data is None:
        return "*"
    node, aux = data
    return f"{node.__module__}.{node.__qualname__}[{_stable(aux)}]({children})"


def _leaf(x: Any) -> tuple:
    """What of a leaf the program depends on: its abstract value as ``jax.jit`` sees it (shape,
    canonical dtype, weak type) and, for a JAX array, its placement."""
    if isinstance(x, jax.core.Tracer):  # called inside another trace: jit's business
        raise _Uncacheable("tracer")
    if isinstance(x, jax.Array):
        kind = ("a", str(x.sharding))
    elif isinstance(x, np.ndarray | np.generic | bool | int | float | complex):
        kind = ("n", type(x).__name__)
    else:
        raise _Uncacheable(type(x).__name__)
    aval = jax.typeof(x)
    return (*kind, aval.shape, str(aval.dtype), bool(aval.weak_type))


class CachedJit:
    """``jax.jit(fun)`` whose traced programs persist in :func:`executable_cache` (see module)."""

    def __init__(self, fun: Callable[..., Any], name: str | None = None) -> None:
        self._fun = fun
        self._jit = jax.jit(fun)
        self._name = name or f"{fun.__module__}.{fun.__qualname__}"
        # (treedef, leaf signature) -> (jitted flat call, output treedef), or None: plain jit.
        self._programs: dict[tuple, tuple[Callable[..., Any], Any] | None] = {}
        functools.update_wrapper(self, fun)

    def __call__(self, *args: Any) -> Any:
        folder = _folder
        if folder is None or jax.config.jax_disable_jit:
            return self._jit(*args)
        leaves, treedef = jax.tree.flatten(args)
        try:
            signature = (treedef, tuple(_leaf(x) for x in leaves))
        except _Uncacheable:
            return self._jit(*args)
        program = self._programs.get(signature, False)
        if program is False:
            with _lock:
                program = self._programs.get(signature, False)
                if program is False:
                    program = self._program(folder, treedef, signature[1], leaves)
                    self._programs[signature] = program
        if program is None:
            return self._jit(*args)
        call, out_tree = program
        try:
            out = call(*leaves)
        except Exception:  # the stored program refuses these arguments: jit's answer instead
            self._programs[signature] = None
            return self._jit(*args)
        return jax.tree.unflatten(out_tree, out)

    def _program(self, folder: Path, treedef, signature: tuple, leaves: list) -> Any:
        """The stored or newly exported program of these arguments, or None."""
        try:
            key = json.dumps([_environment(), self._name, _structure(treedef), signature])
        except Exception:  # _Uncacheable, or a value json cannot write: the plain jit call
            return None
        digest = hashlib.sha256(key.encode()).hexdigest()
        path = folder / f"{self._name.rsplit('.', 1)[-1]}-{digest[:40]}.jaxexport"
        loaded = _load(path, key)
        if loaded is None:
            loaded = self._export(path, key, treedef, leaves)
        if loaded is None:
            return None
        exported, out_tree = loaded
        if exported.nr_devices == 1:
            return jax.jit(exported.call), out_tree
        call = _split_call(exported, leaves)
        return None if call is None else (call, out_tree)

    def _export(self, path: Path, key: str, treedef, leaves: list) -> Any:
        """Trace and export ``fun`` for these arguments (flat in, flat out) and store it."""
        out_trees = []

        def flat(*xs):
            out, out_tree = jax.tree.flatten(self._fun(*jax.tree.unflatten(treedef, xs)))
            out_trees.append(out_tree)
            return out

        try:
            avals = [jax.typeof(x) for x in leaves]
            specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
            checks = [jax.export.DisabledSafetyCheck.custom_call(name) for name in KERNELS]
            exported = jax.export.export(jax.jit(flat), disabled_checks=checks)(*specs)
            # Exported's own serialize() needs the flatbuffers package; its fields pickle (all
            # but the VJP rule, which a forward-only call never asks for).
            fields = {
                f.name: getattr(exported, f.name)
                for f in dataclasses.fields(exported)
                if f.name != "_get_vjp"
            }
            blob = pickle.dumps(
                {"key": key, "exported": fields, "out_tree": out_trees[-1]},
                pickle.HIGHEST_PROTOCOL,
            )
        except Exception:  # not exportable (a callback, an effect): the plain jit call
            return None
        _write(path, blob)
        return exported, out_trees[-1]


def _split_call(exported: Any, leaves: list) -> Callable[..., Any] | None:
    """The call of a program split over several devices (_devices.particle_map), or None.

    Arguments already laid out on the devices keep their layout; the others (uncommitted, on
    one device) are given to every device: called with those alone, the call would be placed
    on one device, which such a program refuses.
    """
    mesh = particle_mesh()
    if mesh is None or mesh.size != exported.nr_devices:
        return None
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())

    def layout(x):
        sh = getattr(x, "sharding", None)
        if isinstance(sh, jax.sharding.NamedSharding) and sh.mesh == mesh:
            return sh
        return whole

    return jax.jit(exported.call, in_shardings=tuple(layout(x) for x in leaves))


def _load(path: Path, key: str) -> Any:
    """(exported program, output treedef) stored at ``path`` under ``key``, or None (missing,
    unreadable, corrupt, stale)."""
    try:
        with open(path, "rb") as f:
            entry = pickle.load(f)
        if not isinstance(entry, dict) or entry.get("key") != key:
            return None
        return jax.export.Exported(**entry["exported"], _get_vjp=None), entry["out_tree"]
    except Exception:
        return None


def _write(path: Path, blob: bytes) -> None:
    """Write atomically (a reader never sees half an entry); a failure only skips the entry."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".jaxexport")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(blob)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass


def cached_jit(fun: Callable[..., Any], name: str | None = None) -> CachedJit:
    """``jax.jit(fun)`` (positional arguments only) whose traced programs persist on disk."""
    return CachedJit(fun, name)
