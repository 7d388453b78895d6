import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

# Persistent XLA compilation cache: the optimiser chunks take tens of seconds to compile on this
# CPU; reruns of the suite (and separate test processes) reuse the compiled executables.
import jax  # noqa: E402

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get(
        "TSVEC_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "tsvec", "jax")
    ),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
