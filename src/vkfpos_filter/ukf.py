"""An unscented filter on SE(3) built on filterpy's ``UnscentedKalmanFilter``.

filterpy's UKF works on vectors. Here its state is the error ``delta`` in a
chart around the current pose ``X``: sigma point ``delta_i`` stands for the pose
``X Exp(delta_i)``. The hooks make the unscented transform respect the group:

- ``x_mean_fn``: the weighted Frechet mean of the poses ``Exp(delta_i)``,
  returned as the chart coordinate ``Log(M)``;
- ``residual_x(a, b) = Log(Exp(b)^-1 Exp(a))``: the difference of two chart
  points in the tangent at ``b``, so covariances are right-tangent ones;
- ``state_add(x, dx) = Log(Exp(x) Exp(dx))``.

After every prediction and every update the chart is moved to the new mean
(``X <- X Exp(x)``, ``P <- Jr(x) P Jr(x)^T``, ``x <- 0``), so the sigma points
are always drawn around zero. The measurement is the error
``Log(Z^-1 X Exp(delta))`` observed as zero with covariance R, as in the EKF.

filterpy's own ``rts_smoother`` adds states with ``+`` (it ignores
``state_add``), so smoothing after this filter uses the SE(3) RTS smoother of
:mod:`vkfpos_filter.smoother`.
"""

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from . import se3
from .ekf import DEFAULT_GATE, gate_threshold

__all__ = ["UnscentedSE3Filter", "ukf_forward"]


def _tangent_residual(a, b):
    return se3._log(se3._inverse(se3._exp(b)) @ se3._exp(a))


def _tangent_add(x, dx):
    return se3._log(se3._exp(x) @ se3._exp(dx))


def _tangent_mean(sigmas, weights, iterations=10):
    poses = se3._exp(sigmas)
    mean = np.eye(4)
    for _ in range(iterations):
        step = weights @ se3._log(se3._inverse(mean) @ poses)
        mean = mean @ se3._exp(step)
        if np.abs(step).max() < 1e-13:
            break
    return se3._log(mean)


def _fx(delta, dt, U):
    """Chart at X -> chart at X U: Log(U^-1 Exp(delta) U)."""
    return se3._log(se3._inverse(U) @ se3._exp(delta) @ U)


def _hx(delta, Z_inv_X):
    """Measurement error Log(Z^-1 X Exp(delta))."""
    return se3._log(Z_inv_X @ se3._exp(delta))


class UnscentedSE3Filter:
    """Error-state UKF on SE(3) with the same model as :class:`vkfpos_filter.ekf.EKF`.

    Parameters
    ----------
    gate : float or None
        Chi-square gate probability on the NIS; None disables gating.
    alpha, beta, kappa : float
        Van der Merwe's sigma-point parameters. The default alpha = 1 gives
        non-negative weights and points at sqrt(6) sigma.
    """

    def __init__(self, *, gate=DEFAULT_GATE, alpha=1.0, beta=2.0, kappa=0.0):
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
        self._threshold = gate_threshold(gate)
        self.pose = None

    @property
    def cov(self):
        """Covariance (6, 6) in the right tangent at :attr:`pose`."""
        return self._ukf.P

    def initialize(self, Z, cov):
        self.pose = np.array(Z, dtype=np.float64)
        self._ukf.x = np.zeros(6)
        self._ukf.P = np.array(cov, dtype=np.float64)

    def _recentre(self):
        x = self._ukf.x
        J = se3._jacobian(x, -1.0)
        self.pose = self.pose @ se3._exp(x)
        self._ukf.P = 0.5 * (J @ self._ukf.P @ J.T + (J @ self._ukf.P @ J.T).T)
        self._ukf.x = np.zeros(6)
        self._ukf.sigmas_f = self._ukf.points_fn.sigma_points(self._ukf.x, self._ukf.P)

    def predict(self, U, Q):
        """Propagate with the relative pose U (4, 4) and its tangent covariance Q (6, 6)."""
        self._ukf.Q = Q
        self._ukf.predict(U=U)
        self.pose = self.pose @ U
        self._recentre()

    def update(self, Z, R):
        """Correct with the absolute pose Z (4, 4), covariance R (6, 6); returns (accepted, nis)."""
        x, P = self._ukf.x.copy(), self._ukf.P.copy()
        self._ukf.update(np.zeros(6), R=R, Z_inv_X=se3._inverse(Z) @ self.pose)
        nis = float(self._ukf.y @ self._ukf.SI @ self._ukf.y)
        if nis > self._threshold:
            self._ukf.x, self._ukf.P = x, P
            self._ukf.sigmas_f = self._ukf.points_fn.sigma_points(x, P)
            return False, nis
        self._recentre()
        return True, nis


def ukf_forward(Z, R, valid, U, Q, *, gate, reinit_after):
    """Run :class:`UnscentedSE3Filter` over time-major arrays (N, B, ...) like the EKF pass.

    Returns X, P, nis, accepted, X_prior, P_prior, start with the layout of
    :func:`vkfpos_filter.sequence._forward` (priors for the RTS smoother).
    """
    N, B = valid.shape
    start = np.argmax(valid, axis=0)
    X, P = np.empty((N, B, 4, 4)), np.empty((N, B, 6, 6))
    X_prior, P_prior = np.empty((N, B, 4, 4)), np.empty((N, B, 6, 6))
    nis, accepted = np.full((N, B), np.nan), np.zeros((N, B), bool)
    for b in range(B):
        ukf = UnscentedSE3Filter(gate=gate)
        ukf.initialize(Z[start[b], b], R[start[b], b])
        rejections = 0
        for k in range(N):
            if k > start[b]:
                ukf.predict(U[k - 1, b], Q[k - 1, b])
                X_prior[k, b], P_prior[k, b] = ukf.pose, ukf.cov
                if valid[k, b]:
                    accepted[k, b], nis[k, b] = ukf.update(Z[k, b], R[k, b])
                    rejections = 0 if accepted[k, b] else rejections + 1
                    if reinit_after is not None and rejections >= reinit_after:
                        ukf.initialize(Z[k, b], R[k, b])
                        rejections = 0
            else:
                X_prior[k, b], P_prior[k, b] = ukf.pose, ukf.cov
                accepted[k, b] = k == start[b]
            X[k, b], P[k, b] = ukf.pose, ukf.cov
    return X, P, nis, accepted, X_prior, P_prior, start
