"""Per-particle work split across the host's devices (both cores of a small CPU).

XLA:CPU runs one program's loops on one thread: the per-particle loops of an iteration
(linearising N trajectories, N Stein solves, N energies) used one of this machine's two cores
while the other idled (CPU/wall ≈ 1.3). JAX can present the CPU as several devices
(:func:`use_cpu_devices`, before JAX starts its backend); :func:`particle_map` then runs a
per-particle ``lax.map`` as one ``shard_map`` over the particle axis, each device mapping its
share of the particles on its own thread, with the rest of the step left to the partitioner.
The per-particle arithmetic is unchanged (each particle is computed by the same program as
before, on one device), so the results match the one-device run (tests/test_devices.py).

With one device (the default of a library user who does not ask, and of a GPU) it is a plain
``lax.map``. The particle count is padded to a multiple of the device count by repeating the
last particle, and the padding dropped from the result.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Callable
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ._errors import TsvecInputError

#: ``TSVEC_CPU_DEVICES``: how many devices :func:`use_cpu_devices` asks for (default: the CPUs
#: this process may run on).
ENV_CPU_DEVICES = "TSVEC_CPU_DEVICES"
_AXIS = "particles"

T = TypeVar("T")


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def use_cpu_devices(n: int | None = None, *, spare: int = 0) -> int:
    """Present the CPU to JAX as ``n`` devices (default ``$TSVEC_CPU_DEVICES``, else the CPUs
    this process may use less ``spare``, at least one), so that :func:`particle_map` spreads
    particles over them.

    Must run before JAX creates its CPU backend (before the first computation or
    ``jax.devices()``); later, or when the user configured the count already (JAX's
    ``jax_num_cpu_devices`` or ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``), it
    changes nothing. Returns the device count JAX's CPU backend has or will have.
    """
    if n is None:
        env = os.environ.get(ENV_CPU_DEVICES, "").strip()
        try:
            n = int(env) if env else _cpus() - spare
        except ValueError:
            raise TsvecInputError(f"{ENV_CPU_DEVICES}={env!r} must be a whole number") from None
    n = max(int(n), 1)
    flags = os.environ.get("XLA_FLAGS", "")
    forced = re.search(r"xla_force_host_platform_device_count=(\d+)", flags)
    if forced:
        return int(forced.group(1))
    configured = jax.config.jax_num_cpu_devices
    if configured not in (-1, n):
        return configured
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend is already running: keep what it has
        return len(jax.devices("cpu"))
    return n


@functools.cache
def _mesh(devices: tuple) -> Mesh:
    return Mesh(np.asarray(devices), (_AXIS,))


def particle_mesh() -> Mesh | None:
    """The one-axis mesh over this process's devices of the default backend, None with one."""
    devices = tuple(jax.local_devices())
    return _mesh(devices) if len(devices) > 1 else None


def particle_map(fn: Callable[[Any], T], xs: Any, batch_size: int | None = None) -> T:
    """``lax.map(fn, xs, batch_size=batch_size)``, the particles split over the devices.

    Args:
        fn: ``x -> y`` for one particle; ``x`` is a slice of ``xs`` along axis 0. What it
            closes over (the problem, all particles for a kernel) every device reads whole.
        xs: pytree of arrays with the particle axis (N, ...) first.
        batch_size: as ``lax.map``'s, with one device only. Split over several, each device
            maps its particles one at a time: a vmapped group would batch the LAPACK calls in
            ``fn`` (Cholesky factors, triangular solves), and jaxlib's LAPACK kernels split a
            large batch into tasks on the CPU thread pool and wait for them there, which
            deadlocks once every pool thread is running a device's program (seen with jaxlib
            0.10.2: both threads waiting in ``ParallelBatchMap``). The devices already use
            the cores the batch would have.

    Returns: the pytree of per-particle results stacked along axis 0 (N, ...).
    """
    n = jax.tree.leaves(xs)[0].shape[0]
    mesh = particle_mesh()
    if mesh is None or n < mesh.size:
        return jax.lax.map(fn, xs, batch_size=batch_size)

    d = mesh.size
    pad = -n % d
    if pad:
        xs = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), xs)

    out = jax.shard_map(
        lambda local: jax.lax.map(fn, local),
        mesh=mesh,
        in_specs=PartitionSpec(_AXIS),
        out_specs=PartitionSpec(_AXIS),
        check_vma=False,
    )(xs)
    return jax.tree.map(lambda a: a[:n], out) if pad else out


def settle_particles(tree: T, n: int) -> T:
    """Give a state's arrays the one layout every chunk starts and ends with.

    A jitted function compiles once per input layout; an optimiser's init and its chunk
    would otherwise return states laid out differently (whatever the partitioner chose), and
    the chunk compiled twice (+7 s at start-up, measured). Arrays with the particle axis
    (N, ...) first are split over the devices, the rest replicated. Identity when
    :func:`particle_map` does not split ``n`` particles.
    """
    mesh = particle_mesh()
    if mesh is None or n < mesh.size:
        return tree
    split = jax.sharding.NamedSharding(mesh, PartitionSpec(_AXIS))
    whole = jax.sharding.NamedSharding(mesh, PartitionSpec())

    def settle(a):
        a = jnp.asarray(a)
        sharded = a.ndim >= 1 and a.shape[0] == n and n % mesh.size == 0
        return jax.lax.with_sharding_constraint(a, split if sharded else whole)

    return jax.tree.map(settle, tree)
