"""Particles split over several host devices (tsvec_core._devices): same plans as one device,
no deadlock in the LAPACK-backed solves, one compile per chunk, and the device-count setting.

The split runs in subprocesses: JAX fixes its device count when its backend starts, and this
test process has started it with one device."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tsvec_core import ENV_CPU_DEVICES, TsvecInputError, use_cpu_devices
from tsvec_core._devices import particle_map, settle_particles

_CHILD = r"""
import json, sys
from tsvec_core import use_cpu_devices
use_cpu_devices()
import jax
import numpy as np
from tsvec_core import PlanConfig, plan
from tsvec_core._optimizers import _registry
from tsvec_core._synthetic import sphere_problem

prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
out = {"devices": jax.device_count()}
for method, n in (("tsvec", 5), ("tsvec", 4), ("batch-gn", 3), ("gn", 1)):
    for iters in (1, 40):
        cfg = PlanConfig.paper(method, n_particles=n, iters=iters, report_every=0.05, seed=3)
        res = plan(prob, cfg)
        out[f"{method}-{n}-{iters}"] = {
            "V": res.V.tolist(), "iterations": res.iterations, "status": res.status,
            "best": res.best_poses.tolist(),
        }
out["chunk_compiles"] = _registry._stein_chunk._jit._cache_size()
print(json.dumps(out))
"""

# The executable cache (tsvec_core._compiled) with split programs: stored, then found by a
# fresh process, and called (a split program called like a one-device one is refused, and
# the cache would fall back to tracing every time).
_CACHED_CHILD = r"""
import json, sys
from tsvec_core import use_cpu_devices, set_executable_cache
use_cpu_devices()
import jax
from tsvec_core import PlanConfig, plan
from tsvec_core._optimizers import _registry
from tsvec_core._synthetic import sphere_problem

set_executable_cache(sys.argv[1])
prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
res = plan(prob, PlanConfig.paper("tsvec", n_particles=4, iters=3, seed=3))
used = {
    name: [p is not None for p in fn._programs.values()]
    for name, fn in (("init", _registry._stein_init), ("chunk", _registry._stein_chunk))
}
print(json.dumps({"devices": jax.device_count(), "used": used, "V": res.V.tolist()}))
"""


def _run_child(devices: int, code: str = _CHILD, *args: str) -> dict:
    env = {**os.environ, ENV_CPU_DEVICES: str(devices)}
    env.pop("XLA_FLAGS", None)
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, *args],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"planning with {devices} CPU devices hung (deadlock in the device split?)")
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs() -> tuple[dict, dict]:
    return _run_child(1), _run_child(2)


def test_two_devices_plan_like_one(runs):
    one, two = runs
    assert one["devices"] == 1 and two["devices"] == 2
    for run in ("tsvec-5", "tsvec-4", "batch-gn-3", "gn-1"):
        # One iteration: the same arithmetic up to float32 rounding, which the damped solves
        # amplify (XLA groups the work differently: one device solves the Stein systems four
        # at a time and splits its matrix products over both cores, two devices one by one).
        a, b = one[f"{run}-1"], two[f"{run}-1"]
        np.testing.assert_allclose(b["V"], a["V"], rtol=1e-3, err_msg=run)
        pos_a, pos_b = np.asarray(a["best"])[:, 4:], np.asarray(b["best"])[:, 4:]
        assert np.abs(pos_a - pos_b).max() < 1e-3, run
        # Forty: rounding differences grow along the particles' paths (as between any two
        # builds), the plans stay equally good. Whether the stopping rule fires just before
        # the 40th iteration or not depends on that path (seen in CI: one run "converged",
        # the other "max_iters"), so only the quality is compared.
        a, b = one[f"{run}-40"], two[f"{run}-40"]
        assert {a["status"], b["status"]} <= {"converged", "max_iters"}, run
        # (10 %: chaotic growth of rounding differences moved the pot's default plan by 15 %
        # after 100 iterations, docs/optimizers.md; a broken split is off by far more.)
        assert min(b["V"]) == pytest.approx(min(a["V"]), rel=0.1), run


def test_each_chunk_compiles_once_per_layout(runs):
    one, two = runs
    # tsvec at N = 5 and N = 4: two shapes, so two programs; the init's state and the chunk's
    # own state have one layout (a second layout would compile the chunk again).
    assert one["chunk_compiles"] == 2
    assert two["chunk_compiles"] == 2


def test_split_programs_are_cached_and_used(tmp_path):
    first = _run_child(2, _CACHED_CHILD, str(tmp_path))
    stored = sorted(p.name.split("-")[0] for p in tmp_path.glob("*.jaxexport"))
    assert "stein_init" in stored and "stein_chunk" in stored
    second = _run_child(2, _CACHED_CHILD, str(tmp_path))
    for run in (first, second):
        assert run["devices"] == 2
        assert run["used"] == {"init": [True], "chunk": [True]}, run["used"]
    assert second["V"] == first["V"]


def test_particle_map_is_lax_map():
    xs = jnp.arange(15.0).reshape(5, 3)
    shift = jnp.float32(2.0)
    got = jax.jit(lambda x: particle_map(lambda r: (r * shift).sum(), x, batch_size=2))(xs)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(xs * 2).sum(axis=1))
    tree = {"a": xs, "b": jnp.zeros(())}
    if jax.device_count() == 1:  # this process's usual backend: nothing to split
        assert settle_particles(tree, 5) is tree


def test_device_count_setting(monkeypatch):
    monkeypatch.setenv(ENV_CPU_DEVICES, "two")
    with pytest.raises(TsvecInputError, match=ENV_CPU_DEVICES):
        use_cpu_devices()
    monkeypatch.delenv(ENV_CPU_DEVICES)
    # This process's backend has started: the call changes nothing and says what there is.
    n = len(jax.devices("cpu"))
    assert use_cpu_devices(n + 3) == n


@pytest.mark.parametrize("spare", [0, 1, 64])
def test_default_count_is_the_cpus_less_spare(spare):
    code = (
        "import os; from tsvec_core import use_cpu_devices; "
        f"n = use_cpu_devices(spare={spare}); import jax; "
        "print(n, jax.device_count(), len(os.sched_getaffinity(0)))"
    )
    env = {k: v for k, v in os.environ.items() if k not in (ENV_CPU_DEVICES, "XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    n, devices, cpus = map(int, out.stdout.split())
    assert n == devices == max(1, cpus - spare)
