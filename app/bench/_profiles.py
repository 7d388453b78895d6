"""Benchmark profiles (``--profile paper|quick|smoke``) and the settings of each run."""

from __future__ import annotations

import dataclasses
from typing import Any

from app import defaults
from app.scenes import scene_label

from ._entries import BENCH_SCENES, ENTRY, METHOD_ORDER


@dataclasses.dataclass(frozen=True)
class Profile:
    """Benchmark settings shared by all scenes.

    Attributes:
        steps: horizon T. seeds: default number of seeds.
        methods: per-method overrides of :meth:`tsvec_core.PlanConfig.paper`.
        kernel_length / torus_kernel_length: the paper's l (torus needs more exploration).
        scene_config / sdf_config: keyword arguments of SceneConfig / SdfConfig ({} = defaults).
        builtin_scenes: default scene list.
        estimate_s: rough seconds per run and method (ETA before anything was measured).
    """

    name: str
    steps: int
    seeds: int
    methods: dict[str, dict[str, Any]]
    kernel_length: float = 0.05
    torus_kernel_length: float = 0.1
    scene_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    sdf_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    scenes: tuple[str, ...] = BENCH_SCENES
    estimate_s: dict[str, float] = dataclasses.field(default_factory=dict)


PROFILES: dict[str, Profile] = {
    "paper": Profile(
        name="paper",
        steps=defaults.steps("paper"),  # T = 200, the horizon of `tsvec plan --preset paper`
        seeds=10,
        methods={m: {} for m in METHOD_ORDER},
        estimate_s={
            "lbfgs": 60,
            "ipopt": 600,
            "gn": 20,
            "se": 3000,
            "batch-gn": 900,
            "tsvec-paper": 3000,
            "tsvec": 3000,
        },
    ),
    # The quick profile keeps the paper's weights, modes, K, kernel, step sizes and footprint and
    # cuts what multiplies the cost (measured on the shared 2-core CPU, docs/benchmark.md):
    # T = 100 instead of 200, N = 8 particles, every iterative method capped at 200 iterations
    # (TSVEC and SE stop earlier by the stopping rule, GN / Batch GN by the paper's 1e-4 rule;
    # the paper-update TSVEC has no stopping rule and runs to the cap), SE 600 (3x), IPOPT with
    # the limited-memory Hessian and a 20 s cap, one seed.
    "quick": Profile(
        name="quick",
        steps=defaults.steps("fast"),  # T = 100, the horizon of `tsvec plan` and the studio
        seeds=1,
        methods={
            "lbfgs": dict(iters=300),
            "ipopt": dict(iters=200, time_limit=20.0, ipopt_hessian="limited-memory"),
            "gn": dict(iters=200),
            "se": dict(n_particles=8, iters=600),
            "batch-gn": dict(n_particles=8, iters=200),
            "tsvec-paper": dict(n_particles=8, iters=200),
            "tsvec": dict(n_particles=8, iters=200),
        },
        estimate_s={
            "lbfgs": 20,
            "ipopt": 25,
            "gn": 15,
            "se": 60,
            "batch-gn": 30,
            "tsvec-paper": 60,
            "tsvec": 30,
        },
    ),
    # Test-suite profile: tiny scenes (built-in meshes), short horizon, few iterations.
    "smoke": Profile(
        name="smoke",
        steps=24,
        seeds=1,
        methods={
            "lbfgs": dict(iters=20),
            "ipopt": dict(iters=10, time_limit=10.0),
            "gn": dict(iters=5),
            "se": dict(n_particles=3, iters=5),
            "batch-gn": dict(n_particles=3, iters=5),
            "tsvec-paper": dict(n_particles=3, iters=5),
            "tsvec": dict(n_particles=3, iters=5),
        },
        scene_config=dict(n_points=1500, n_eig=30, knn_k=16),
        sdf_config=dict(width=32, depth=2, steps=100, batch=256, n_train_points=4000, chunk=50),
        scenes=("builtin:torus", "builtin:pot"),
        estimate_s={m: 2.0 for m in METHOD_ORDER},
    ),
}


def run_config(profile: Profile, method: str, scene: str, seed: int, overrides: dict):
    """The :class:`tsvec_core.PlanConfig` of one (scene, entry, seed) run of a profile.

    The entry's own settings, then the profile's for the entry (else for its core method), the
    scene's kernel length, the seed, then ``overrides`` (command-line options; None = unset).
    Settings the method has no use for (particles of a single-trajectory method, the kernel
    and update rule of a non-Stein method) are dropped.
    """
    from tsvec_core import PlanConfig, method_spec

    entry = ENTRY[method]
    spec = method_spec(entry.core)
    kw = dict(entry.overrides)
    kw.update(profile.methods.get(method, profile.methods.get(entry.core, {})))
    kl = profile.torus_kernel_length if scene_label(scene) == "torus" else profile.kernel_length
    kw.update(kernel_length=kl, seed=seed, report_every=1.0)
    kw.update({k: v for k, v in overrides.items() if v is not None})
    if not spec.particles:
        kw.pop("n_particles", None)
    if not spec.stein:
        for k in ("kernel", "variant"):
            kw.pop(k, None)
    return PlanConfig.paper(entry.core, **kw)
