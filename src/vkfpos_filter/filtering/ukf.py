"""An unscented filter on SE(3) built on filterpy's ``UnscentedKalmanFilter``.

filterpy's UKF works on vectors. Here its state is the error ``delta`` in a
chart around the current pose ``X``: sigma point ``delta_i`` stands for the pose
``X Exp(delta_i)``. The hooks make the unscented transform respect the group:

- ``x_mean_fn``: the weighted Frechet mean of the poses ``Exp(delta_i)``,
  returned as the chart coordinate ``Log(M)``;
- ``residual_x(a, b) = Log(Exp(b)^-1 Exp(a))``: the difference of two chart
  points in the tangent at ``b``, so covariances are right-tangent ones;
- ``state_add(x, dx) = Log(Exp(x) Exp(dx))``.

Every prediction and every update starts from the chart at the current pose
(``x = 0``, ``P`` = the pose's covariance) and ends by moving the chart to the
new mean (``X <- X Exp(x)``, ``P <- Jr(x) P Jr(x)^T``). The measurement is the
error ``Log(Z^-1 X Exp(delta))`` observed as zero with covariance R, as in the
EKF; the gate, the rejection count and the re-initialization are the EKF's
(this class only replaces its prediction and correction).

filterpy's own ``rts_smoother`` adds states with ``+`` (it ignores
``state_add``), so smoothing after this filter uses the SE(3) RTS smoother of
:mod:`vkfpos_filter.filtering.smoother`.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from ..lie import _se3
from .ekf import FixedNoiseEKF
from .forward import DEFAULT_GATE, DEFAULT_REINIT_AFTER

__all__ = ["UnscentedSE3Filter"]


def _tangent_residual(a, b):
    return _se3.log(_se3.inverse(_se3.exp(b)) @ _se3.exp(a))


def _tangent_add(x, dx):
    return _se3.log(_se3.exp(x) @ _se3.exp(dx))


def _tangent_mean(sigmas, weights, iterations=10):
    poses = _se3.exp(sigmas)
    mean = np.eye(4)
    for _ in range(iterations):
        step = weights @ _se3.log(_se3.inverse(mean) @ poses)
        mean = mean @ _se3.exp(step)
        if np.abs(step).max() < 1e-13:
            break
    return _se3.log(mean)


def _fx(delta, dt, U):
    """Chart at X -> chart at X U: Log(U^-1 Exp(delta) U)."""
    return _se3.log(_se3.inverse(U) @ _se3.exp(delta) @ U)


def _hx(delta, Z_inv_X):
    """Measurement error Log(Z^-1 X Exp(delta))."""
    return _se3.log(Z_inv_X @ _se3.exp(delta))


class UnscentedSE3Filter(FixedNoiseEKF):
    """Error-state UKF on SE(3) with the model and the policy of :class:`vkfpos_filter.filtering.ekf.FixedNoiseEKF`.

    One sequence at a time (no batch axes).

    Parameters
    ----------
    gate, reinit_after : as for :class:`~vkfpos_filter.filtering.ekf.FixedNoiseEKF`.
    alpha, beta, kappa : float
        Van der Merwe's sigma-point parameters. The default alpha = 1 gives
        non-negative weights and points at sqrt(6) sigma.
    """

    def __init__(
        self, *, gate: float = DEFAULT_GATE, reinit_after: int | None = DEFAULT_REINIT_AFTER, alpha: float = 1.0,
        beta: float = 2.0, kappa: float = 0.0,
    ) -> None:  # fmt: skip
        super().__init__(gate=gate, reinit_after=reinit_after)
        points = MerweScaledSigmaPoints(6, alpha=alpha, beta=beta, kappa=kappa)
        self._ukf = UnscentedKalmanFilter(
            dim_x=6,
            dim_z=6,
            dt=1.0,
            hx=_hx,
            fx=_fx,
            points=points,
            x_mean_fn=_tangent_mean,
            residual_x=_tangent_residual,
            state_add=_tangent_add,
        )

    def _at_current_pose(self):
        """filterpy's state: the chart at the current pose."""
        self._ukf.x = np.zeros(6)
        self._ukf.P = self.cov.copy()

    def _recentred(self, pose):
        """(pose, cov) with the chart moved from ``pose`` to its mean ``pose Exp(x)``."""
        x = self._ukf.x
        J = _se3.jr(x)
        P = J @ self._ukf.P @ J.T
        return pose @ _se3.exp(x), 0.5 * (P + P.T)

    def _predict(self, U, F, Q):
        self._at_current_pose()
        self._ukf.Q = Q
        self._ukf.predict(U=U)
        self.pose, self.cov = self._recentred(self.pose @ U)

    def _correct(self, Z, R):
        self._at_current_pose()
        self._ukf.sigmas_f = self._ukf.points_fn.sigma_points(self._ukf.x, self._ukf.P)
        self._ukf.update(np.zeros(6), R=R, Z_inv_X=_se3.inverse(Z) @ self.pose)
        r = self._ukf.y
        nis = float(r @ self._ukf.SI @ r)
        if nis > self._threshold:
            return self.pose, self.cov, np.False_, nis, r
        pose, cov = self._recentred(self.pose)
        return pose, cov, np.True_, nis, r
