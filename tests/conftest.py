import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

# Persistent XLA compilation cache: the optimiser chunks take tens of seconds to compile on this
# CPU; reruns of the suite (and separate test processes) reuse the compiled executables. The same
# folder as `tsvec plan`, the studio and the bench (app/defaults.py).
from app import defaults  # noqa: E402

defaults.enable_jax_cache()


import pytest  # noqa: E402

import tsvec_core  # noqa: E402


@pytest.fixture(autouse=True)
def _executable_cache_off_after_each_test():
    """A test that runs ``tsvec plan`` in process turns the executable cache on, in the user's
    cache folder, as the CLI does; the next test starts with it off again (test_compiled.py
    turns it on in its own temporary folder)."""
    yield
    tsvec_core.set_executable_cache(None)
