"""Method-agnostic figures of a planned trajectory.

Energies are those of the problem (object frame). Coverage figures are reported in the mesh's
own units (object lengths times ``scale``):

* ``roi_covered_fraction``: ROI points (weight > 0.1) within the footprint radius ``2σ`` of some
  waypoint;
* ``time_over_roi_fraction``: waypoints whose nearest cloud point is an ROI point and lies
  within the footprint radius;
* ``sdf_abs_mean`` / ``sdf_abs_max``: |f| along the path (distance to the surface);
* ``align_deg_mean`` / ``align_deg_max``: angle between the tool z-axis and the SDF normal;
* ``path_length``: length of the polyline through the waypoint positions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from . import _energy, _lie
from ._compiled import cached_jit
from ._problem import Problem

ROI_THRESHOLD = 0.1


@jax.jit
def _geometry(problem: Problem, X: jax.Array):
    def one(x):
        p = _lie.translation(x)
        f, g = jax.value_and_grad(lambda q: problem.sdf_fn(problem.sdf_params, q))(p)
        n = g / jnp.sqrt(jnp.sum(g**2) + 1e-12)
        cosang = jnp.clip(jnp.dot(_lie.z_axis(x), n), -1.0, 1.0)
        return f, jnp.degrees(jnp.arccos(cosang))

    return jax.vmap(one)(X)


#: V and its terms of one trajectory (T, 7): the one executable behind the metrics and the
#: planner's snapshots and results.
jit_terms = cached_jit(_energy.energy_terms)


def trajectory_metrics(
    problem: Problem, poses: np.ndarray, *, scale: float = 1.0, units: str = "unitless"
) -> dict[str, float | str]:
    """Energies and coverage figures of one trajectory ``poses`` (T, 7) wxyz_xyz, object frame."""
    X = jnp.asarray(poses, jnp.float32)
    out: dict[str, float | str] = {k: float(v) for k, v in jit_terms(problem, X).items()}
    f, ang = (np.asarray(a, np.float64) for a in _geometry(problem, X))
    pos = np.asarray(poses, np.float64)[:, 4:]
    pts = np.asarray(problem.points, np.float64)
    roi = np.asarray(problem.roi) > ROI_THRESHOLD
    radius = 2.0 * float(problem.footprint_sigma)
    if roi.any():
        d_roi, _ = cKDTree(pos).query(pts[roi], k=1)
        covered = float(np.mean(d_roi <= radius))
    else:
        covered = 0.0
    d_near, i_near = cKDTree(pts).query(pos, k=1)
    over = float(np.mean(roi[i_near] & (d_near <= radius)))
    out.update(
        roi_covered_fraction=covered,
        time_over_roi_fraction=over,
        sdf_abs_mean=float(np.mean(np.abs(f)) * scale),
        sdf_abs_max=float(np.max(np.abs(f)) * scale),
        align_deg_mean=float(np.mean(ang)),
        align_deg_max=float(np.max(ang)),
        path_length=float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=-1)) * scale),
        footprint_radius=radius * scale,
        units=units,
    )
    return out
