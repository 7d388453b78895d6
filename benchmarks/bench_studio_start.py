"""How long the studio takes to be ready to plan on the default scene (the pot).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_studio_start.py [--cold]

Prints the seconds from start until the scene is ready (prepared, SDF and its grid loaded or
built) and until the JIT warm-up is done (the first plan then starts without compiling), with
the persistent XLA cache and the executable cache on as `tsvec serve` has them, and the CPU
seconds used by then (this process and its finished children: less sensitive to a busy
machine than the wall time). ``--cold``: empty scene, SDF, XLA and executable caches (a fresh
machine); default: the caches as they are (a warm start).
"""

import os
import sys
import tempfile
import time

if "--cold" in sys.argv:
    cold = tempfile.mkdtemp(prefix="tsvec-cold-")
    os.environ["TSVEC_CACHE_DIR"] = cold
    os.environ["TSVEC_JAX_CACHE"] = os.path.join(cold, "jax")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
t0 = time.monotonic()
from tsvec_core import use_cpu_devices  # noqa: E402

use_cpu_devices(spare=1)  # as `tsvec serve` does (one core left to the browser)
from app import defaults  # noqa: E402
from app.studio.server import Studio, StudioOptions  # noqa: E402

defaults.enable_jax_cache()
defaults.enable_executable_cache()  # as `tsvec serve` does
defaults.enable_native_cache()  # the C++ kernels: built here on a cold start
studio = Studio(StudioOptions(data_dir=tempfile.mkdtemp(prefix="tsvec-cold-data-"), port=0))
studio.wait_scene_ready(900)
t_scene = time.monotonic() - t0
while studio.session.warm_seconds is None and time.monotonic() - t0 < 900:
    time.sleep(0.02)
t_warm = time.monotonic() - t0
cpu = sum(os.times()[:4])  # user + system, of this process and its waited-for children
kind = "cold" if "--cold" in sys.argv else "warm"
print(
    f"{kind}: scene ready {t_scene:.1f} s, JIT warm {t_warm:.1f} s after start "
    f"(warm-up itself {studio.session.warm_seconds:.1f} s; {cpu:.1f} s CPU), "
    f"load {os.getloadavg()[0]:.1f}",
    flush=True,
)
studio.close()
