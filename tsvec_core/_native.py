"""The native CPU kernels: built once per machine, loaded, registered with JAX.

``_native_kernels.cc`` holds three small C++ loops that XLA:CPU runs 2-3x slower as gathers
(the ergodic term's basis contractions and the k-nearest selection; see :mod:`._basis_ops`,
which holds their JAX references and chooses between the two). This module turns the source
into a shared library the first time a process needs it and registers its handlers as XLA FFI
targets:

* the compiler is ``$CXX`` or the first of ``c++``, ``g++``, ``clang++`` on the ``PATH``, with
  ``-O3 -march=native`` (retried without ``-march=native`` when that fails) against the FFI
  headers that ship with jaxlib;
* the library is kept in :func:`native_cache` (``set_native_cache``; the app uses its cache
  folder, otherwise a per-user temporary folder) under a key of the source, the compiler and
  its version, the flags, jaxlib's version and the CPU (``-march=native`` code runs only on
  the CPU it was built for); written atomically, so concurrent processes agree, and loaded only
  when the folder and the file belong to this user and nobody else can write them;
* ``$TSVEC_NATIVE`` chooses: ``auto`` (default) uses the kernels when they build and the JAX
  path otherwise, with one warning saying why; ``off`` never builds them; ``require`` raises
  when they cannot be built (CI uses it so that the fast path is the tested one).

Nothing here changes a result beyond float32 summation order: tests/test_native.py compares
every kernel with its JAX reference, values and gradients.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

#: ``TSVEC_NATIVE``: ``auto`` (default), ``off`` or ``require`` (see the module docstring).
ENV_NATIVE = "TSVEC_NATIVE"
NATIVE_MODES = ("auto", "off", "require")
#: The FFI handlers ``_native_kernels.cc`` exports (registered under these names).
KERNELS = ("tsvec_basis_contract", "tsvec_basis_sum", "tsvec_select_smallest")

_SOURCE = Path(__file__).with_name("_native_kernels.cc")
_FLAGS = ("-O3", "-std=c++17", "-shared", "-fPIC", "-ffp-contract=fast", "-fno-math-errno")
_BUILD_TIMEOUT_S = 300

_log = logging.getLogger(__name__)
_lock = threading.Lock()
_cache: Path | None = None


@dataclasses.dataclass(frozen=True)
class NativeStatus:
    """Whether the native kernels are in use in this process, and why (not)."""

    available: bool
    mode: str
    reason: str
    library: str | None = None
    build_seconds: float = 0.0


_status: NativeStatus | None = None


class NativeBuildError(RuntimeError):
    """``TSVEC_NATIVE=require`` and the kernels could not be built or loaded."""


def native_mode() -> str:
    """``$TSVEC_NATIVE`` checked: one of :data:`NATIVE_MODES`."""
    mode = os.environ.get(ENV_NATIVE, "auto").strip().lower() or "auto"
    if mode in ("0", "no", "false"):
        mode = "off"
    if mode not in NATIVE_MODES:
        from ._errors import TsvecInputError

        raise TsvecInputError(f"{ENV_NATIVE}={mode!r} must be one of {', '.join(NATIVE_MODES)}")
    return mode


def set_native_cache(folder: str | os.PathLike | None) -> Path:
    """Keep the built library in ``folder`` (``None``: the per-user temporary default)."""
    global _cache
    _cache = Path(folder).expanduser() if folder is not None else None
    return native_cache()


def native_cache() -> Path:
    if _cache is not None:
        return _cache
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"tsvec-native-{uid}"


def native_status() -> NativeStatus:
    """Build (once per machine), load and register the kernels on first call (thread-safe)."""
    global _status
    if _status is not None:
        return _status
    with _lock:
        if _status is None:
            _status = _load()
            if _status.build_seconds:
                _log.info(
                    "tsvec_core: native CPU kernels built in %.1f s: %s",
                    _status.build_seconds,
                    _status.library,
                )
            if not _status.available and _status.mode == "auto":
                _log.warning(
                    "tsvec_core: native CPU kernels not used (%s); the JAX path is "
                    "slower. TSVEC_NATIVE=off hides this message.",
                    _status.reason,
                )
    return _status


def native_available() -> bool:
    """Whether the kernels are registered and JAX's default backend is the CPU."""
    import jax

    if jax.default_backend() != "cpu":
        return False
    return native_status().available


def _load() -> NativeStatus:
    mode = native_mode()
    if mode == "off":
        return NativeStatus(False, mode, f"{ENV_NATIVE}=off")
    try:
        path, seconds = _build()
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:
            if seconds:  # built just now: a real failure
                raise
            # A cached library that does not load (truncated by a full disk, say): build again.
            path.unlink(missing_ok=True)
            path, seconds = _build()
            lib = ctypes.CDLL(str(path))
        import jax

        for name in KERNELS:
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), "cpu")
    except Exception as e:  # no compiler, a failed build, a library that does not load
        reason = str(e).strip() or type(e).__name__
        if mode == "require":
            msg = f"native kernels required ({ENV_NATIVE}=require): {reason}"
            raise NativeBuildError(msg) from e
        return NativeStatus(False, mode, reason)
    return NativeStatus(True, mode, "built" if seconds else "cached", str(path), seconds)


def _compiler() -> str:
    env = os.environ.get("CXX", "").strip()
    candidates = [env] if env else ["c++", "g++", "clang++"]
    for c in candidates:
        found = shutil.which(c)
        if found:
            return found
    raise FileNotFoundError(
        "no C++ compiler found (set CXX, or install one: apt-get install build-essential)"
    )


def _cpu_signature() -> str:
    """What ``-march=native`` depends on: the CPU model and its feature flags."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
        lines = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))][:2]
        return "\n".join(lines)
    except OSError:
        return platform.processor()


def _check_private(path: Path) -> None:
    """Refuse to load code that someone else could have written (a shared temporary folder)."""
    st = path.stat()
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise PermissionError(f"{path} belongs to another user: not loaded")
    if st.st_mode & 0o022:
        raise PermissionError(f"{path} is writable by others: not loaded")


def _private_folder(folder: Path) -> None:
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    _check_private(folder)


def _build() -> tuple[Path, float]:
    """The library's path (built now if missing) and the seconds the build took (0: cached)."""
    import jax
    import jaxlib

    cxx = _compiler()
    version = subprocess.run(
        [cxx, "--version"], capture_output=True, text=True, timeout=30, check=False
    ).stdout
    source = _SOURCE.read_bytes()
    include = jax.ffi.include_dir()
    key = hashlib.sha256()
    for part in (
        source,
        cxx.encode(),
        version.encode(),
        " ".join(_FLAGS).encode(),
        jaxlib.__version__.encode(),
        platform.machine().encode(),
        _cpu_signature().encode(),
    ):
        key.update(part)
        key.update(b"\0")
    folder = native_cache()
    _private_folder(folder)
    path = folder / f"tsvec_native-{key.hexdigest()[:32]}.so"
    if path.exists():
        _check_private(path)
        return path, 0.0
    t0 = time.perf_counter()
    fd, tmp = tempfile.mkstemp(prefix=".build-", suffix=".so", dir=folder)
    os.close(fd)
    try:
        errors = []
        for arch in (["-march=native"], []):
            cmd = [cxx, *_FLAGS, *arch, f"-I{include}", str(_SOURCE), "-o", tmp]
            r = subprocess.run(
                cmd, capture_output=True, text=True, timeout=_BUILD_TIMEOUT_S, check=False
            )
            if r.returncode == 0:
                os.chmod(tmp, 0o755)
                os.replace(tmp, path)
                return path, time.perf_counter() - t0
            tail = [ln for ln in r.stderr.splitlines() if "error" in ln.lower()][-3:]
            errors.append(f"{' '.join(cmd[:1] + arch)}: " + ("; ".join(tail) or "failed"))
        raise RuntimeError("the C++ build failed: " + " | ".join(errors))
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
