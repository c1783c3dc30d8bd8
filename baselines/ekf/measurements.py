"""Per-camera Gaussians turned into the filter's twist measurements, assigned to output steps.

:func:`_prepare` converts every present relative-pose Gaussian of a
:class:`vobench.measurements.CameraMeasurements` into a twist measurement ``z = se3_log(T(y)) / dt_c``
with the first-order twist-space covariance (:func:`vobench.geometry.relative_pose_cov_to_twist_cov`),
and lists per output step the measurements whose own interval's midpoint it contains, in midpoint order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vobench.geometry import relative_pose_to_twist, relative_pose_to_twist_jacobian
from vobench.measurements import CameraMeasurements, MeasurementStatus


@dataclass(eq=False)
class _Prepared:
    """What :func:`fuse` computes from the measurements alone (reused by :func:`tune` across configs).

    ``z (P, C, 6)`` twist measurements, ``r (P, C, 6, 6)`` their twist-space covariances *before*
    any covariance scale (symmetrised ``J C J^T``), ``status`` the initial status (OUTSIDE marked),
    ``events`` per output step the ``(ks, cs)`` index arrays of its measurements in midpoint order.
    """

    measurements: CameraMeasurements
    z: np.ndarray
    r: np.ndarray
    status: np.ndarray
    events: list


def _prepare(measurements: CameraMeasurements) -> _Prepared:
    m = measurements
    n_steps, n_slots, n_cams = m.n_steps, m.n_slots, m.n_cameras
    present = m.present
    spans = m.spans()                                                           # (P, C, 2)
    z = np.zeros((n_slots, n_cams, 6))
    r = np.zeros((n_slots, n_cams, 6, 6))
    status = np.zeros((n_slots, n_cams), dtype=np.int8)
    events: list = [(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)) for _ in range(n_steps)]
    if present.any():
        dt_tc = (spans[..., 1] - spans[..., 0])[present]
        y = m.means[present]
        jac = relative_pose_to_twist_jacobian(y, dt_tc)
        z[present] = relative_pose_to_twist(y, dt_tc)
        rz = jac @ m.covariances[present] @ np.swapaxes(jac, -1, -2)
        r[present] = 0.5 * (rz + np.swapaxes(rz, -1, -2))
        # each measurement in the output step holding its interval's midpoint, in midpoint order
        ks, cs = np.nonzero(present)
        mid = spans[ks, cs].mean(axis=-1)
        step = np.searchsorted(m.timestamps, mid, side="right") - 1
        inside = (step >= 0) & (step < n_steps)
        status[ks[~inside], cs[~inside]] = MeasurementStatus.OUTSIDE
        order = np.lexsort((cs, mid))
        order = order[inside[order]]
        bounds = np.searchsorted(step[order], np.arange(n_steps + 1), side="left")
        for t in range(n_steps):
            sel = order[bounds[t]:bounds[t + 1]]
            if len(sel):
                events[t] = (ks[sel], cs[sel])
    return _Prepared(m, z, r, status, events)
