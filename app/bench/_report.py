"""Tables, summary and plots of the benchmark from its run records (``results.csv``,
``table.md``, ``summary.json``, ``plots/``)."""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ._entries import BENCH_SCENES, METHOD_LABEL, METHOD_ORDER, PAPER_TABLE, SCENE_LABEL, SINGLE
from ._profiles import Profile
from ._runs import COVERAGE, CSV_FIELDS, TERMS, json_default


def write_csv(path: Path, records: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
        w.writeheader()
        for r in _sorted(records):
            w.writerow({k: r.get(k, "") for k in CSV_FIELDS})


def _sorted(records):
    so = {s: i for i, s in enumerate(BENCH_SCENES + ("cylinder",))}
    mo = {m: i for i, m in enumerate(METHOD_ORDER)}
    return sorted(
        records, key=lambda r: (so.get(r["scene"], 99), r["scene"], mo[r["method"]], r["seed"])
    )


def aggregate(records: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """(scene, method) -> mean / std / min / max over seeds of every numeric column."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["scene"], r["method"]), []).append(r)
    agg = {}
    for key, rs in groups.items():
        ok = [r for r in rs if not r["failed"]]
        a: dict[str, Any] = {"n": len(rs), "n_failed": len(rs) - len(ok), "runs": rs}
        for c in TERMS + COVERAGE + ("iterations", "time_s"):
            v = np.array([r[c] for r in ok], float)
            a[c] = {
                "mean": float(v.mean()) if len(v) else float("nan"),
                "std": float(v.std()) if len(v) else float("nan"),
                "min": float(v.min()) if len(v) else float("nan"),
                "max": float(v.max()) if len(v) else float("nan"),
            }
        a["status"] = sorted({r["status"] for r in rs})
        agg[key] = a
    return agg


def _e(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.2e}"


def _t(x: float) -> str:
    return "–" if not np.isfinite(x) else (f"{x:.3g}" if x < 100 else f"{x:.0f}")


def table_markdown(records: list[dict[str, Any]], with_paper: bool = True) -> str:
    """Table I layout: per scene, the single-trajectory group, then the particle group.

    Each cell is the mean over seeds; V also shows ± the standard deviation over seeds (0 for the
    deterministic methods, which run once). Bold: the lowest mean V of each group in a scene.
    With ``with_paper`` the paper's V and iterations are added as the last columns.
    """
    agg = aggregate(records)
    scenes = [s for s in _scene_order(records)]
    head = "| Scen. | Method | V_s | V_a | V_f | V_e | **V** (± std) | Iter. | Time (s) | runs |"
    sep = "|---|---|---|---|---|---|---|---|---|---|"
    if with_paper:
        head += " paper V | paper Iter. |"
        sep += "---|---|"
    lines = [head, sep]
    for s in scenes:
        for group in (SINGLE, tuple(m for m in METHOD_ORDER if m not in SINGLE)):
            present = [m for m in group if (s, m) in agg]
            vals = {m: agg[(s, m)]["V"]["mean"] for m in present}
            finite = {m: v for m, v in vals.items() if np.isfinite(v)}
            best = min(finite, key=finite.get) if finite else None
            for m in present:
                a = agg[(s, m)]
                cells = [_e(a[t]["mean"]) for t in TERMS[:4]]
                v = f"{_e(a['V']['mean'])} ± {a['V']['std']:.1e}"
                if m == best:
                    v = f"**{v}**"
                fail = f" ({a['n_failed']} failed)" if a["n_failed"] else ""
                row = (
                    f"| {SCENE_LABEL.get(s, s)} | {METHOD_LABEL[m]} | "
                    + " | ".join(cells)
                    + f" | {v} | {_t(a['iterations']['mean'])} | {_t(a['time_s']['mean'])} | "
                    + f"{a['n']}{fail} |"
                )
                if with_paper:
                    p = PAPER_TABLE.get(s, {}).get(m, "n/a")
                    if p is None:
                        row += " – | – |"
                    elif p == "n/a":
                        row += " | |"
                    else:
                        row += f" {p[4]:.2e} | {p[5]} |"
                lines.append(row)
    return "\n".join(lines) + "\n"


def paper_table_markdown() -> str:
    """The paper's Table I (all columns), for side-by-side reading."""
    lines = [
        "| Scen. | Method | V_s | V_a | V_f | V_e | V | Iter. | Time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s, rows in PAPER_TABLE.items():
        for m in METHOD_ORDER:
            p = rows.get(m)
            cells = ["–"] * 7 if p is None else [f"{x:.2e}" for x in p[:5]] + [str(p[5]), str(p[6])]
            lines.append(f"| {SCENE_LABEL[s]} | {METHOD_LABEL[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def coverage_markdown(records: list[dict[str, Any]]) -> str:
    """Coverage figures (mesh units) of the best trajectory, mean over seeds."""
    agg = aggregate(records)
    units = {r["scene"]: r.get("units", "") for r in records}
    lines = [
        "| Scen. | Method | ROI covered | time over ROI | mean abs SDF | mean align (deg) | "
        "path length | units |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in _scene_order(records):
        for m in METHOD_ORDER:
            if (s, m) not in agg:
                continue
            a = agg[(s, m)]
            lines.append(
                f"| {SCENE_LABEL.get(s, s)} | {METHOD_LABEL[m]} | "
                f"{a['roi_covered_fraction']['mean']:.1%} | "
                f"{a['time_over_roi_fraction']['mean']:.1%} | {_e(a['sdf_abs_mean']['mean'])} | "
                f"{a['align_deg_mean']['mean']:.1f} | {a['path_length']['mean']:.3g} | "
                f"{units[s]} |"
            )
    return "\n".join(lines) + "\n"


def ordering_markdown(records: list[dict[str, Any]]) -> str:
    """Per scene: methods sorted by mean V (ours and the paper's) and the paper's claims checked."""
    agg = aggregate(records)
    lines = [
        "| Scen. | our ordering (mean V, low → high) | paper ordering | TSVEC lowest | "
        "Batch GN < GN | SE worst | TSVEC / GN (ours, paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in _scene_order(records):
        ours = {
            m: agg[(s, m)]["V"]["mean"]
            for m in METHOD_ORDER
            if (s, m) in agg and np.isfinite(agg[(s, m)]["V"]["mean"])
        }
        paper = {m: p[4] for m, p in PAPER_TABLE.get(s, {}).items() if p is not None}

        def order(d):
            return " < ".join(METHOD_LABEL[m] for m in sorted(d, key=d.get))

        def claims(d):
            if not d:
                return ("", "", "")
            lo = min(d, key=d.get) == "tsvec" if "tsvec" in d else None
            bg = d["batch-gn"] < d["gn"] if {"batch-gn", "gn"} <= d.keys() else None
            se = max(d, key=d.get) == "se" if "se" in d else None
            return tuple("" if c is None else ("yes" if c else "**no**") for c in (lo, bg, se))

        c = claims(ours)
        ratio = ""
        if {"tsvec", "gn"} <= ours.keys():
            ratio = f"{ours['tsvec'] / ours['gn']:.2f}"
            if {"tsvec", "gn"} <= paper.keys():
                ratio += f", {paper['tsvec'] / paper['gn']:.2f}"
        lines.append(
            f"| {SCENE_LABEL.get(s, s)} | {order(ours)} | {order(paper) if paper else ''} | "
            f"{c[0]} | {c[1]} | {c[2]} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def _scene_order(records):
    seen = []
    for r in _sorted(records):
        if r["scene"] not in seen:
            seen.append(r["scene"])
    return seen


def _load_avg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def write_outputs(out: Path, records, *, profile: Profile, scenes, data_dir, stream) -> None:
    """CSV, Markdown tables, summary and plots from all run records in ``out``."""
    from app import bench_plots

    write_csv(out / "results.csv", records)
    md = [
        f"# tsvec bench — profile `{profile.name}`\n",
        f"{len(records)} runs; generated {_dt.datetime.now().isoformat(timespec='seconds')}; "
        f"load average at the end {_load_avg()} on {os.cpu_count()} CPUs.\n",
        "## Energies (Table I layout)\n",
        table_markdown(records),
        "\n## Orderings\n",
        ordering_markdown(records),
        "\n## Coverage of the best trajectory\n",
        coverage_markdown(records),
    ]
    (out / "table.md").write_text("\n".join(md))
    summary = {
        "profile": dataclasses.asdict(profile),
        "n_runs": len(records),
        "load_average_end": _load_avg(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "total_run_s": float(sum(r["time_s"] for r in records)),
        "created": _dt.datetime.now().isoformat(timespec="seconds"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=json_default))
    bench_plots.plot_all(out, records, data_dir=data_dir, scene_config=profile.scene_config)
    stream.write(f"wrote {out}/results.csv, table.md, plots/\n")
