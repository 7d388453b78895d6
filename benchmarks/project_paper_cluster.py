"""Projected wall time of ``tsvec bench --profile paper`` on W Ray workers, from measured costs.

Measure the per-iteration cost of every method at the paper's settings with a short run of the
paper profile on this machine, then project::

    tsvec bench --profile paper --scenes bunny --iters 4 --seeds 1 --out /tmp/paperprobe
    python benchmarks/project_paper_cluster.py /tmp/paperprobe --workers 1 2 8 16 32 64 128

Per-run cost = iterations × measured seconds per iteration (median over the iterations after the
first, which includes compilation) + the measured compile time. Iterations: the paper profile's
fixed counts for TSVEC and SE; for the methods with a stopping rule (GN, Batch GN, LBFGS) the
paper's Table I count for the scene (its cap where the paper reports a failure); IPOPT its time
cap (with the exact Hessian an iteration costs minutes on a CPU, so the cap binds) unless the
probe measured it. Runs: the paper profile's seeds for the particle methods, one run for the
deterministic ones, on every scene. Wall time on W workers of the probe machine's speed:
longest-first list scheduling, the order ``tsvec bench --ray`` submits in.
"""

from __future__ import annotations

import argparse
import heapq
import json
import sys
from pathlib import Path

import numpy as np

from app import bench


def measured_costs(probe: Path) -> dict[str, tuple[float, float]]:
    """method -> (seconds per iteration, compile seconds) from a probe's runs and histories."""
    out: dict[str, tuple[float, float]] = {}
    for f in sorted((probe / "runs").glob("*.json")):
        r = json.loads(f.read_text())
        if r.get("failed"):
            continue
        h = probe / "histories" / f"{f.stem}.npz"
        with np.load(h) as d:
            th = np.asarray(d["time_history"], float)
        if len(th) < 3:
            continue
        out[r["method"]] = (float(np.median(np.diff(th[1:]))), float(r.get("compile_s", 0.0)))
    return out


def run_costs(costs: dict[str, tuple[float, float]], methods: list[str]) -> list[tuple]:
    """(seconds, scene, method) for every run of the paper profile."""
    profile = bench.PROFILES["paper"]
    runs = []
    for scene in bench.BENCH_SCENES:
        for m in methods:
            cfg = bench.run_config(profile, m, scene, 0, {})
            base = bench.core_method(m)
            paper = bench.PAPER_TABLE.get(scene, {}).get(m)
            if base in ("gn", "batch-gn", "lbfgs"):
                iters = paper[5] if paper else cfg.iters
            else:
                iters = cfg.iters
            if m in costs:
                per_it, comp = costs[m]
                s = iters * per_it + comp
                if cfg.time_limit is not None:
                    s = min(s, cfg.time_limit + comp)
            elif base == "ipopt" and cfg.time_limit is not None:
                s = float(cfg.time_limit)
            else:
                raise SystemExit(f"the probe has no run of {m}: add it to the probe's --methods")
            seeds = 1 if m in bench.SINGLE else profile.seeds
            runs += [(s, scene, m)] * seeds
    return runs


def makespan(runs: list[tuple], workers: int) -> float:
    """Longest-first list scheduling of the runs on ``workers`` identical workers."""
    load = [0.0] * workers
    for s, *_ in sorted(runs, reverse=True):
        heapq.heapreplace(load, load[0] + s)
    return max(load)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("probe", type=Path, help="--out folder of a short paper-profile run")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 8, 16, 32, 64, 128])
    p.add_argument("--methods", nargs="+", help="default: the paper profile's methods")
    args = p.parse_args(argv)
    costs = measured_costs(args.probe)
    if not costs:
        sys.stderr.write(f"no usable runs in {args.probe}/runs\n")
        return 2
    methods = args.methods or [
        m for m in bench.METHOD_ORDER if m in bench.PROFILES["paper"].methods
    ]
    for m, (per_it, comp) in costs.items():
        print(f"{m:12s} {per_it:8.3f} s/iteration, compile {comp:5.1f} s")
    runs = run_costs(costs, methods)
    total = sum(r[0] for r in runs)
    longest = max(runs)
    print(
        f"{len(runs)} runs, {total / 3600:.0f} worker-hours; longest run "
        f"{longest[0] / 3600:.1f} h ({longest[2]} on {longest[1]})"
    )
    per_method = {m: sum(r[0] for r in runs if r[2] == m) / 3600 for m in methods}
    print("worker-hours per method: " + ", ".join(f"{m} {h:.1f}" for m, h in per_method.items()))
    print("| workers | " + " | ".join(str(w) for w in args.workers) + " |")
    print("|---|" + "---|" * len(args.workers))
    print(
        "| wall time (h) | "
        + " | ".join(f"{makespan(runs, w) / 3600:.1f}" for w in args.workers)
        + " |"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
