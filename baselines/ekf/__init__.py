"""EKF fusion of per-camera MDN pose distributions: the paper's classical fusion baseline.

The paper feeds each camera's Mixture Density Network output (means and covariances) to the ROS
``robot_localization`` EKF (Moore & Stouch 2016). This module rebuilds that filter with filterpy.

Input (:class:`CameraMeasurements`): for every camera ``c`` and each of *its own* frame pairs
``(k-1, k)`` a moment-matched Gaussian over the 6-DoF relative vehicle pose ``y_(k-1,k)`` between
that camera's own frame times, expressed in the vehicle frame of ``k-1``: mean ``(t_x, t_y, t_z
[m], roll, pitch, yaw [rad])`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:mod:`vobench.geometry`)
and its ``6 x 6`` covariance; NaN/inf rows mark a missing pair. The filter's output steps are
the intervals of ``timestamps`` (the reference camera's frames). Without ``camera_timestamps``
every camera's pairs are those output steps (one shared clock).

State and motion model:

* ``constant_velocity`` (default): the 6-D body twist ``x = (v [m/s], w [rad/s])`` of the vehicle
  (robot_localization's body-frame velocity block), random walk ``x_t = x_(t-1) + q``,
  ``P <- P + dt Q`` (robot_localization's ``P = J P J^T + dt Q`` with ``J = I``). Chosen as the
  default because every measurement is a per-frame *average* twist; car accelerations change the
  twist by only ~0.1-0.3 m/s per 50-100 ms frame, which the process noise absorbs, while an
  acceleration state is observed only through differences of noisy twists (it adds lag/overshoot
  without a direct measurement). This is the design in ``reference/methods.md``.
* ``constant_acceleration``: 9-D state ``(v, w, a)`` with linear acceleration ``a`` [m/s^2] as in
  robot_localization's 15-D state (which has linear acceleration only), ``v <- v + dt a``.

Asynchronous cameras: a body-twist state makes each camera's own time span natural. Measurement
``(k, c)`` is the average twist over camera ``c``'s own interval, ``z = se3_log(T(y)) / dt_c``
with ``dt_c`` *its own* frame gap, and it is fused in the output step that contains its
interval's midpoint (the average twist over an interval equals the twist at its midpoint to
second order), in midpoint order; nothing is resampled onto the reference clock. A measurement
whose midpoint falls outside the output span is not used (status ``OUTSIDE``).

Measurements: the relative pose is converted to twist space exactly,
``z = se3_log(T(y)) / dt`` (the constant twist that moves the vehicle by ``T(y)`` in ``dt``), so
``h(x) = H x`` with ``H = [I_6 | 0]`` is linear and filterpy's ``KalmanFilter`` is the filter
object; the "extended" part is the linearised covariance mapping
``R_z = J R_y J^T`` with ``J = dz/dy = (1/dt) Jr^-1(xi) blockdiag(R^T, E(rpy))``
(:func:`relative_pose_to_twist_jacobian`: ``Jr^-1`` the inverse right Jacobian of SE(3),
``E`` the Euler-rate to body-rate matrix). ``dt`` comes from the real frame timestamps (nuScenes
sweeps are 50 or 100 ms apart). Cameras are fused by sequential filterpy updates (per-update ``R``),
each gated *before* the update by the squared Mahalanobis distance of its innovation against
the 6-dof chi-square quantile of ``gate_probability`` (filterpy computes ``mahalanobis`` only after
updating). filterpy's update is the Joseph form; ``P`` is re-symmetrised after every update.
The fused pose is integrated outside the filter by SE(3) composition:
``T_(t-1,t) = se3_exp(dt x_t)``, chained with :func:`vobench.geometry.chain_relative_poses`.

Correlated cameras (``EkfConfig.correlation_model``). The six cameras' MDN errors are strongly
correlated (translation-error correlation 0.57-0.89 between cameras on the default data: they
see the same motion through the same kind of network, and share blur, lighting and dynamic
scenes), so sequential independent updates count the shared error six times and the filter is
overconfident (train/val NEES 41 for a 6-D state). Three models:

* ``independent``: the sequential updates above (the paper's / robot_localization's EKF).
* ``joint`` (the correlation-aware model): all measurements assigned to an output step form
  one stacked measurement ``Z = H x + e``, ``H = [I; ...; I]``, with
  ``Cov(e_i, e_j) = rho_ij R_i^1/2 R_j^1/2`` (``R^1/2`` the *symmetric* square root of each
  measurement's twist-space covariance, so ``R_ii = R_i``; the symmetric root is basis
  invariant, unlike a Cholesky factor, and two cameras with equal covariances get
  ``rho R``), i.e. ``R = D (C kron I_6) D`` with ``D = blockdiag(R_i^1/2)``, PSD for every PSD
  correlation matrix ``C``. Its update is computed exactly in information form as one 6-D
  update: ``Lambda = H^T R^-1 H = sum_ij W_ij A_i A_j``, ``z = Lambda^-1 sum_ij W_ij A_i A_j z_j``,
  ``R_eq = Lambda^-1`` with ``A_i = R_i^-1/2`` (vectorised before the loop) and ``W = C^-1``
  (cached per camera set). ``rho_ij`` is ``pair_correlations`` (per camera pair) or the scalar
  ``correlation``, estimated by :func:`estimate_camera_correlation` from normalised train/val
  residuals ``u_i = R_i^-1/2 (z_i - x_true)``, for which the model gives
  ``E[u_i u_j^T] = rho_ij I``. Two slots of one camera in one step (own clocks faster than the
  reference's) are taken as uncorrelated (different frame pairs); ``C`` is then floored to stay
  positive definite. With ``rho = 0`` this equals the sequential updates (tested).
* ``covariance_intersection``: the step's measurements are fused by fast covariance intersection
  (Niehsen 2002: ``Lambda = sum w_i R_i^-1``, ``w_i ~ 1 / tr R_i``), consistent for *any*
  unknown correlation but conservative when the errors are partly independent (an option; it
  needs no estimated parameter).

Under ``joint`` and ``covariance_intersection`` each measurement is gated on its own against the
predicted state of the step (status and ``mahalanobis_sq`` stay per measurement slot); the
accepted ones are combined. ``joint`` is the model to use when train/val residuals are
available: it keeps the independent part of each camera's error (covariance intersection
throws it away) and is consistent when the correlation is right (Monte-Carlo test).

Tuning (:func:`tune`) follows the paper (noise settings picked by a search) but on
training/validation streams only: streams marked ``split="test"`` are refused. A coordinate
search over the correlation treatment, the per-camera covariance scales, process noise, initial
covariance and gate, ranked by translation RMSE [m] + 10 x rotation RMSE [rad] of the per-frame
RPE (10 = sqrt of MC-Fusion's lambda = 100 on squared angles); a range whose edge wins is
widened. The global measurement-noise scale is then set by consistency, not RPE: scaling
``R``, ``Q``, ``P0`` (and the gate threshold) by one factor changes no estimate, so the factor is
chosen to make the train/val NEES equal to 6 (:class:`TuneSpec`, ``calibrate_nees``).

Consistency afterwards: :func:`run_sequence` stores the posterior twists, covariances and every
measurement's status (``ekf_outputs.npz``, no ground truth involved); :func:`consistency_frame`
and :func:`summarise_consistency` compute the NEES against the ground truth from the results
folder (``results/tables/ekf_consistency.md``).

Layout: :mod:`~baselines.ekf.config` (:class:`EkfConfig`), :mod:`~baselines.ekf.measurements`
(Gaussians to twist measurements; the measurement type itself is :class:`vobench.measurements.CameraMeasurements`),
:mod:`~baselines.ekf.filter` (:func:`fuse`), :mod:`~baselines.ekf.tuning` (:func:`tune`,
:func:`estimate_camera_correlation`), :mod:`~baselines.ekf.method` (:func:`run_sequence`, :func:`fit`),
:mod:`~baselines.ekf.simulation` (:func:`simulate_stream`); the twist/Jacobian maths is in
:mod:`vobench.geometry` and the NEES / stored outputs in :mod:`vobench.consistency`. Every name is
re-exported here.
"""

from __future__ import annotations

from baselines.ekf.config import (
    CORRELATION_MODELS,
    ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE,
    ROBOT_LOCALIZATION_PROCESS_NOISE,
    STATE_MODELS,
    EkfConfig,
    load_config,
)
from baselines.ekf.filter import FusedResult, fuse
from baselines.ekf.method import fit, mcfusion_measurements, run_sequence, tune_on_sequences
from baselines.ekf.simulation import simulate_stream
from baselines.ekf.tuning import (
    CORRELATION_OPTIONS,
    TuneResult,
    TuneSpec,
    estimate_camera_correlation,
    evaluate_config,
    tune,
)
from vobench.consistency import consistency_frame, nees, nees_bounds, save_outputs, summarise_consistency
from vobench.geometry import (
    relative_pose_cov_to_twist_cov,
    relative_pose_to_twist,
    relative_pose_to_twist_jacobian,
    relative_poses_to_twists,
    twist_cov_to_relative_pose_cov,
    twist_to_relative_pose,
)
from vobench.measurements import CameraMeasurements, MeasurementStatus


def rpe_per_frame(estimated_relative, true_relative):
    """Deprecated (kept so old imports work): per-frame RPE; use
    :func:`vobench.learning.metrics.consecutive_rpe` (its RMSE) or
    :func:`vobench.evaluate.relative_errors` on the pairs ``(i, i + 1)`` (per pair).

    Args:
        estimated_relative, true_relative: ``(T, 4, 4)`` motions ``T_(t-1)<-t``.

    Returns:
        ``(translation error (T,) m, rotation error (T,) rad)`` of ``inv(true) @ estimated``.

    Raises:
        MetricError: different step counts, or motions that are not SE(3).
    """
    import warnings

    import numpy as np

    from vobench.errors import GeometryError, MetricError, TrajectoryError
    from vobench.evaluate import relative_errors
    from vobench.trajectory import Trajectory

    warnings.warn("baselines.ekf.rpe_per_frame is deprecated; use vobench.learning.metrics.consecutive_rpe",
                  DeprecationWarning, stacklevel=2)
    try:
        est = Trajectory.from_relative(estimated_relative)
        ref = Trajectory.from_relative(true_relative)
        n = len(ref)
        pairs = np.c_[0:n - 1, 1:n]
        trans, _ = relative_errors(ref, est, pairs, "trans_part")
        rot, _ = relative_errors(ref, est, pairs, "angle_rad")
    except (ValueError, TrajectoryError, GeometryError) as exc:
        raise MetricError(f"rpe_per_frame: {exc}") from exc
    return trans, rot


__all__ = [
    "STATE_MODELS",
    "ROBOT_LOCALIZATION_PROCESS_NOISE",
    "ROBOT_LOCALIZATION_ACCEL_PROCESS_NOISE",
    "EkfConfig",
    "CameraMeasurements",
    "FusedResult",
    "fuse",
    "TuneSpec",
    "TuneResult",
    "tune",
    "load_config",
    "run_sequence",
    "mcfusion_measurements",
    "tune_on_sequences",
    "fit",
    "relative_pose_to_twist",
    "twist_to_relative_pose",
    "relative_pose_to_twist_jacobian",
    "relative_pose_cov_to_twist_cov",
    "twist_cov_to_relative_pose_cov",
    "relative_poses_to_twists",
    "nees",
    "nees_bounds",
    "CORRELATION_MODELS",
    "CORRELATION_OPTIONS",
    "estimate_camera_correlation",
    "evaluate_config",
    "save_outputs",
    "consistency_frame",
    "summarise_consistency",
    "rpe_per_frame",
    "simulate_stream",
    "MeasurementStatus",
]
