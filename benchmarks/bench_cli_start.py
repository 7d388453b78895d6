"""Seconds from launching ``tsvec plan`` until its first iteration is done (issue 11: ≤ 5 s warm).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_cli_start.py [--runs 3] [-- PLAN ARGS]

Launches ``python -m app.cli plan`` (default ``--scene builtin:pot --iters 30``) as a new
process each run and times, from the launch, the lines it prints: the scene read, the SDF
read and "compiled and ran the first chunk" (the first iteration done: everything before it
is start-up), and the CPU seconds the process had used by then (``/proc``, Linux: less
sensitive to a busy machine than the wall time). The caches are as they are (a warm start
after one earlier run); the first run fills them when they are cold. Prints each run with
the load average, then the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

MARKS = {"scene ": "scene", "sdf: ": "sdf", "compiled and ran the first chunk": "first_iteration"}


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process (nan where /proc is missing)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def one_run(plan_args: list[str]) -> dict[str, float]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "plan", *plan_args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    seen: dict[str, float] = {}
    assert proc.stderr is not None
    for line in proc.stderr:
        for mark, name in MARKS.items():
            if mark in line and name not in seen:
                seen[name] = time.monotonic() - t0
                if name == "first_iteration":
                    seen["cpu_first_iteration"] = _cpu_seconds(proc.pid)
    proc.wait()
    seen["exit"] = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f"tsvec plan failed with exit code {proc.returncode}")
    return seen


def main() -> None:
    argv = sys.argv[1:]
    plan_args = ["--scene", "builtin:pot", "--iters", "30"]
    if "--" in argv:
        plan_args = argv[argv.index("--") + 1 :]
        argv = argv[: argv.index("--")]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    args = p.parse_args(argv)
    firsts, cpus = [], []
    for i in range(args.runs):
        load = os.getloadavg()[0]
        r = one_run(plan_args)
        firsts.append(r.get("first_iteration", float("nan")))
        cpus.append(r.get("cpu_first_iteration", float("nan")))
        parts = ", ".join(f"{k} {v:.2f} s" for k, v in r.items())
        print(f"run {i + 1}: {parts} (load {load:.2f})", flush=True)
    print(
        f"first iteration after {statistics.median(firsts):.2f} s wall, "
        f"{statistics.median(cpus):.2f} s CPU (medians of {len(firsts)})"
    )


if __name__ == "__main__":
    main()
