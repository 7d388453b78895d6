"""Plots of ``tsvec bench`` results (matplotlib, Agg backend; no display needed).

* :func:`plot_convergence`: per scene, best V against iteration and against wall time, one line
  per method (seed with the median final V; the band spans all seeds of the particle methods).
* :func:`plot_trajectories`: per scene, one 3-D panel per method with the best trajectory over
  the seeds drawn on the point cloud: cloud grey, ROI green, path coloured by time (light to dark
  red), tool z-axes every few waypoints.
* :func:`render_trajectory`: one trajectory on one cloud (used for the pot drawing task).

Inputs are the files ``tsvec bench`` writes: ``runs/*.json``, ``histories/*.npz`` and
``scenes/<scene>.npz`` (a subsample of the cloud with its ROI, object frame).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from app.bench import METHOD_COLOR, METHOD_LABEL, METHOD_ORDER  # noqa: E402

# Method order, labels and colours: the bench's own (one table of the benchmark entries).
ORDER, LABEL = METHOD_ORDER, METHOD_LABEL


def _z_axes(wxyz: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrices of unit quaternions (…, 4) wxyz -> (…, 3)."""
    w, x, y, z = (wxyz[..., i] for i in range(4))
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def _view(points: np.ndarray, roi: np.ndarray) -> tuple[float, float]:
    """Camera (elev, azim) looking at the ROI from outside: along centroid → ROI centroid."""
    c = points.mean(0)
    sel = roi > 0.1
    d = (points[sel].mean(0) - c) if sel.any() else np.array([1.0, 1.0, 1.0])
    n = np.linalg.norm(d)
    d = d / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    elev = float(np.degrees(np.arcsin(np.clip(d[2], -1, 1))))
    azim = float(np.degrees(np.arctan2(d[1], d[0])))
    return float(np.clip(elev, -60, 60)), azim


def draw_trajectory(
    ax,
    points: np.ndarray,
    roi: np.ndarray,
    poses: np.ndarray,
    *,
    title: str = "",
    axis_len: float = 0.04,
    axis_every: int = 5,
    view: tuple[float, float] | None = None,
) -> None:
    """Cloud (grey, ROI green), path coloured by time, z-axes; all in the same frame.

    Points behind the object (seen from the camera) are drawn fainter so the ROI side reads.
    """
    elev, azim = view if view is not None else _view(points, roi)
    e, a = np.radians(elev), np.radians(azim)
    cam = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    c = points.mean(0)
    front = (points - c) @ cam >= 0
    sel = roi > 0.1
    for mask, color, alpha, size in (
        (~sel & ~front, "#9aa8c0", 0.10, 1.5),
        (~sel & front, "#5f7fb0", 0.35, 2.0),
        (sel, "#2ca02c", 0.75, 3.0),
    ):
        p = points[mask]
        if len(p):
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=size, c=color, alpha=alpha, linewidths=0)
    pos = poses[:, 4:]
    seg = np.stack([pos[:-1], pos[1:]], axis=1)
    lc = Line3DCollection(seg, cmap="Reds", linewidths=1.8)
    lc.set_array(np.linspace(0.25, 1.0, len(seg)))
    lc.set_clim(0.0, 1.0)
    ax.add_collection3d(lc)
    idx = np.arange(0, len(poses), max(axis_every, 1))
    z = _z_axes(poses[idx, :4])
    ax.quiver(
        pos[idx, 0],
        pos[idx, 1],
        pos[idx, 2],
        z[:, 0],
        z[:, 1],
        z[:, 2],
        length=axis_len,
        color="#1f3b73",
        linewidths=0.6,
        arrow_length_ratio=0.0,
    )
    lo, hi = points.min(0), points.max(0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 0.8
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    try:
        ax.set_box_aspect((1, 1, 1))
    except AttributeError:  # old matplotlib
        pass
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)


def render_trajectory(path: Path, points, roi, poses, title: str = "", **kw) -> Path:
    """One trajectory on one cloud, saved as a PNG."""
    fig = plt.figure(figsize=(5, 5), dpi=110)
    ax = fig.add_subplot(projection="3d")
    draw_trajectory(ax, np.asarray(points), np.asarray(roi), np.asarray(poses), title=title, **kw)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def _runs_by(records: list[dict[str, Any]]) -> dict[str, dict[str, list[dict]]]:
    out: dict[str, dict[str, list[dict]]] = {}
    for r in records:
        out.setdefault(r["scene"], {}).setdefault(r["method"], []).append(r)
    return out


def _key(r: dict) -> str:
    return f"{r['scene']}__{r['method']}__s{r['seed']}"


def plot_convergence(out: Path, scene: str, runs: dict[str, list[dict]]) -> Path:
    """Best V vs iteration and vs wall time for every method on one scene."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110)
    for m in ORDER:
        if m not in runs:
            continue
        hs = []
        for r in runs[m]:
            f = out / "histories" / f"{_key(r)}.npz"
            if f.is_file():
                with np.load(f) as d:
                    hs.append((r, d["V_history"].copy(), d["time_history"].copy()))
        if not hs:
            continue
        hs.sort(key=lambda x: x[0]["V"])
        r, V, t = hs[len(hs) // 2]
        col = METHOD_COLOR[m]
        lab = f"{LABEL[m]} (V={r['V']:.3g})"
        if len(V):
            axes[0].plot(np.arange(1, len(V) + 1), V, color=col, label=lab, lw=1.4)
            axes[1].plot(t, V, color=col, label=lab, lw=1.4)
        if len(hs) > 1:  # spread over seeds: min/max envelope on the common iteration range
            n = min(len(h[1]) for h in hs)
            if n > 1:
                stack = np.stack([h[1][:n] for h in hs])
                axes[0].fill_between(
                    np.arange(1, n + 1), stack.min(0), stack.max(0), color=col, alpha=0.15, lw=0
                )
    for ax, xl in zip(axes, ("iteration", "wall time (s, incl. JIT compilation)"), strict=True):
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("best V")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_xscale("log")
    axes[1].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{scene}: energy of the best particle", fontsize=10)
    fig.tight_layout()
    path = out / "plots" / f"bench_{scene}_convergence.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_trajectories(out: Path, scene: str, runs: dict[str, list[dict]]) -> Path | None:
    """Best trajectory (over seeds) of every method on the scene's cloud, one panel each."""
    cloud = out / "scenes" / f"{scene}.npz"
    if not cloud.is_file():
        return None
    with np.load(cloud) as d:
        points, roi = d["points"].copy(), d["roi"].copy()
    methods = [m for m in ORDER if m in runs]
    if not methods:
        return None
    cols = min(3, len(methods))
    rows = int(np.ceil(len(methods) / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.2 * rows), dpi=100)
    view = _view(points, roi)
    for i, m in enumerate(methods):
        r = min(runs[m], key=lambda r: r["V"] if np.isfinite(r["V"]) else np.inf)
        f = out / "histories" / f"{_key(r)}.npz"
        if not f.is_file():
            continue
        with np.load(f) as d:
            poses = d["best_poses"].copy()
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        draw_trajectory(ax, points, roi, poses, title=f"{LABEL[m]}: V={r['V']:.3g}", view=view)
    fig.suptitle(f"{scene}: best trajectory per method", fontsize=10)
    fig.tight_layout()
    path = out / "plots" / f"bench_{scene}_trajectories.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_all(out: Path, records: list[dict[str, Any]], **_: Any) -> list[Path]:
    """Every plot for the records found in ``out``."""
    paths: list[Path] = []
    for scene, runs in _runs_by(records).items():
        paths.append(plot_convergence(out, scene, runs))
        p = plot_trajectories(out, scene, runs)
        if p is not None:
            paths.append(p)
    return paths
