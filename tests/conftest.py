import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

# Persistent XLA compilation cache: the optimiser chunks take tens of seconds to compile on this
# CPU; reruns of the suite (and separate test processes) reuse the compiled executables. The same
# folder as `tsvec plan`, the studio and the bench (app/defaults.py).
from app import defaults  # noqa: E402

defaults.enable_jax_cache()
