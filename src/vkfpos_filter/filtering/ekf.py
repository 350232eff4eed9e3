"""The error-state extended Kalman filter on SE(3), exact to first order.

State: the camera pose ``X = T_wc`` and the covariance ``P`` of the error
``delta`` in ``X_true = X Exp(delta)`` (right tangent, order (rho, theta)).
All functions are batched over leading axes: B independent sequences filter in
one call, identical to B separate runs.

Prediction (the RPR output ``U`` is the control, ``Q`` its tangent covariance,
noise model ``U_true = U Exp(w)``, ``w ~ N(0, Q)``)::

    X^- = X U
    F   = Ad(U^-1)                  # X Exp(d) U = X U Exp(Ad(U^-1) d)
    P^- = F P F^T + Q

Correction (the APR output ``Z`` is the measurement of the pose, ``R`` its
tangent covariance, noise model ``X_true = Z Exp(v)``, ``v ~ N(0, R)``): the
error function ``e(X) = Log(Z^-1 X)`` is zero-mean with covariance ``R`` at the
true pose (GTSAM's prior factor). Linearizing ``e(X^- Exp(delta))`` at 0::

    r = Log((X^-)^-1 Z)             # innovation, = -e(X^-)
    H = Jl^-1(r)                    # = Jr^-1(e(X^-)), exact Jacobian of e
    S = H P^- H^T + R               # the noise enters e with Jacobian -I
    K = P^- H^T S^-1
    delta = K r
    P+ = (I - K H) P^- (I - K H)^T + K R K^T      # Joseph form
    X  = X^- Exp(delta)
    P  = Jr(delta) P+ Jr(delta)^T   # reset: chart of X^- -> chart of X
    NIS = r^T S^-1 r                # chi-square with 6 dof when consistent

Writing the innovation in the chart of ``X^-`` instead gives the equivalent
form ``r = delta + Jl(r) v``: H = I with the noise mapped by ``M = Jl(r)``
(``Jl(r) r = r``); both give the same gain, update and NIS, and both tend to
the textbook ``H = I, M = I`` as ``r -> 0``.

The reset follows from ``X^- Exp(delta + eps) = X Exp(Jr(delta) eps)`` to first
order: the posterior error, centred at ``delta`` in the old chart, is
``Jr(delta) eps`` in the chart of the corrected pose. The iterated update
(``iterations > 1``) relinearizes ``e`` at ``X^- Exp(delta_i)`` with
``H_i = Jr^-1(e_i) Jr(delta_i)`` (Gauss-Newton on the posterior).

Index convention shared with the smoother: step k (k >= 1) predicts frame k
from frame k-1 with ``U_k`` and ``F_k = Ad(U_k^-1)``, then corrects with
``Z_k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from ..lie import _se3
from ..lie._arrays import as_float_array, as_pose, symmetric, transpose
from .forward import DEFAULT_GATE, DEFAULT_REINIT_AFTER, ITERATION_TOL, after_update, check_policy, gate_threshold

__all__ = ["FixedNoiseEKF", "UpdateInfo", "predict", "update", "as_covariance"]


@dataclass(frozen=True)
class UpdateInfo:
    """What a correction did, per batch element.

    Attributes
    ----------
    accepted : ndarray of bool, shape (...)
        The measurement was applied (it passed the gate).
    nis : ndarray of shape (...)
        Normalized innovation squared r^T S^-1 r (NaN where there was no measurement).
    residual : ndarray of shape (..., 6)
        Innovation r = Log((X^-)^-1 Z) in the tangent at the prior (rho, theta).
    reinitialized : ndarray of bool, shape (...)
        The filter was reset to the measurement after too many rejections.
    """

    accepted: np.ndarray
    nis: np.ndarray
    residual: np.ndarray
    reinitialized: np.ndarray


def _predict(X, P, U, F, Q):
    X_prior = X @ U  # X^- = X U
    P_prior = F @ P @ transpose(F) + Q  # P^- = F P F^T + Q
    return X_prior, symmetric(P_prior)


def _gain(P, H, R):
    S = H @ P @ transpose(H) + R  # S = H P H^T + R
    K = transpose(np.linalg.solve(S, H @ P))  # K = P H^T S^-1  (S, P symmetric)
    return S, K


def _update(X, P, Z, R, threshold, iterations):
    """One correction on a batch; returns (X, P, accepted, nis, residual)."""
    r = _se3.log(_se3.inverse(X) @ Z)  # r = Log((X^-)^-1 Z)
    H = _se3.jl_inv(r)  # H = Jl^-1(r)
    S, K = _gain(P, H, R)
    nis = np.einsum("...i,...i->...", r, np.linalg.solve(S, r[..., None])[..., 0])  # r^T S^-1 r
    accepted = nis <= threshold
    delta = np.einsum("...ij,...j->...i", K, r)  # delta = K r
    for _ in range(iterations - 1):
        X_i = X @ _se3.exp(delta)
        e = _se3.log(_se3.inverse(Z) @ X_i)  # e_i = Log(Z^-1 X^- Exp(delta_i))
        H = _se3.jr_inv(e) @ _se3.jr(delta)  # H_i = Jr^-1(e_i) Jr(delta_i)
        S, K = _gain(P, H, R)
        step = np.einsum("...ij,...j->...i", H, delta) - e
        delta_next = np.einsum("...ij,...j->...i", K, step)  # delta_{i+1} = K_i (H_i delta_i - e_i)
        converged = np.max(np.abs(delta_next - delta), initial=0.0) < ITERATION_TOL
        delta = delta_next
        if converged:
            break
    I_KH = np.eye(6) - K @ H
    P_post = I_KH @ P @ transpose(I_KH) + K @ R @ transpose(K)  # Joseph form
    J = _se3.jr(delta)  # Jr(delta)
    P_post = symmetric(J @ P_post @ transpose(J))  # reset to the chart of X^- Exp(delta)
    X_post = X @ _se3.exp(delta)  # X = X^- Exp(delta)
    X_out = np.where(accepted[..., None, None], X_post, X)
    P_out = np.where(accepted[..., None, None], P_post, P)
    return X_out, P_out, accepted, nis, r


def as_covariance(C: ArrayLike, name: str) -> FloatArray:
    """``C`` as a float array (..., 6, 6), checked symmetric and positive definite (an InputError naming
    ``name`` otherwise)."""
    C = as_float_array(C, name, (6, 6))
    if np.abs(C - transpose(C)).max(initial=0.0) > 1e-9 * max(1.0, np.abs(C).max(initial=0.0)):
        raise InputError(f"`{name}` must be symmetric")
    try:
        np.linalg.cholesky(C)
    except np.linalg.LinAlgError as error:
        raise InputError(f"`{name}` must be positive definite") from error
    return C


def predict(X: ArrayLike, P: ArrayLike, U: ArrayLike, Q: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Prediction step with the relative pose ``U`` as control.

    Parameters
    ----------
    X : array_like of shape (..., 4, 4)
        Posterior pose T_wc at frame k-1.
    P : array_like of shape (..., 6, 6)
        Its covariance in the right tangent (rho, theta).
    U : array_like of shape (..., 4, 4)
        Relative pose T_{k-1}^-1 T_k.
    Q : array_like of shape (..., 6, 6)
        Covariance of U in its right tangent.

    Returns
    -------
    X_prior : ndarray of shape (..., 4, 4)
        ``X U``.
    P_prior : ndarray of shape (..., 6, 6)
        ``Ad(U^-1) P Ad(U^-1)^T + Q``.
    """
    X, U = as_pose(X, "X"), as_pose(U, "U")
    return _predict(X, as_covariance(P, "P"), U, _se3.adjoint(_se3.inverse(U)), as_covariance(Q, "Q"))


def update(
    X: ArrayLike, P: ArrayLike, Z: ArrayLike, R: ArrayLike, *, gate: float | None = DEFAULT_GATE, iterations: int = 1
) -> tuple[FloatArray, FloatArray, UpdateInfo]:
    """Correction step with the absolute pose ``Z`` as measurement (h = identity).

    Parameters
    ----------
    X : array_like of shape (..., 4, 4)
        Prior pose X^-.
    P : array_like of shape (..., 6, 6)
        Prior covariance P^-.
    Z : array_like of shape (..., 4, 4)
        Measured pose T_wc.
    R : array_like of shape (..., 6, 6)
        Covariance of the measurement in its right tangent.
    gate : float or None
        Chi-square gate probability on the NIS (6 dof); None disables gating.
    iterations : int
        1 for the EKF, more for the iterated EKF.

    Returns
    -------
    X, P : ndarray
        Posterior (unchanged where the measurement was rejected).
    info : UpdateInfo
    """
    if int(iterations) < 1:
        raise InputError(f"`iterations` must be >= 1, got {iterations}")
    X, Z = as_pose(X, "X"), as_pose(Z, "Z")
    X_post, P_post, accepted, nis, r = _update(
        X, as_covariance(P, "P"), Z, as_covariance(R, "R"), gate_threshold(gate), int(iterations)
    )
    return X_post, P_post, UpdateInfo(accepted, nis, r, np.zeros_like(accepted))


class FixedNoiseEKF:
    """SE(3) error-state EKF with fixed noise: RPR as control, APR as measurement (see module notes).

    :class:`vkfpos_filter.EKF` (:mod:`vkfpos_filter.fusion.adaptive`) is this filter with ``noise="adaptive"``
    as well.

    Parameters
    ----------
    gate : float or None
        Chi-square gate probability for APR updates (default 0.999); None
        accepts every measurement.
    reinit_after : int or None
        Re-initialize from the APR after this many consecutive rejected updates
        (default 10); None never does.
    iterations : int
        Iterations of the update (1: EKF; more: iterated EKF).

    Attributes
    ----------
    pose : ndarray of shape (..., 4, 4)
        Current estimate of T_wc.
    cov : ndarray of shape (..., 6, 6)
        Its covariance in the right tangent (rho, theta).

    Examples
    --------
    >>> ekf = FixedNoiseEKF()
    >>> ekf.initialize(Z0, R0)
    >>> ekf.predict(U1, Q1)
    >>> info = ekf.update(Z1, R1)
    """

    def __init__(
        self, *, gate: float | None = DEFAULT_GATE, reinit_after: int | None = DEFAULT_REINIT_AFTER, iterations: int = 1
    ) -> None:
        check_policy(gate, reinit_after, iterations)
        self.gate = gate
        self.reinit_after = reinit_after
        self.iterations = int(iterations)
        self._threshold = gate_threshold(gate)
        self.pose: FloatArray | None = None
        self.cov: FloatArray | None = None
        self.rejections: np.ndarray | None = None

    def __repr__(self) -> str:
        state = "not initialized" if self.pose is None else f"batch {self.pose.shape[:-2]}"
        return f"{type(self).__name__}({self._settings()}; {state})"

    def _settings(self) -> str:
        return f"gate={self.gate}, reinit_after={self.reinit_after}, iterations={self.iterations}"

    def initialize(self, Z: ArrayLike, cov: ArrayLike) -> None:
        """Start from a pose (..., 4, 4) with covariance (..., 6, 6); the leading axes set the batch."""
        Z = as_pose(Z, "Z")
        cov = as_covariance(cov, "cov")
        shape = np.broadcast_shapes(Z.shape[:-2], cov.shape[:-2])
        self.pose = np.broadcast_to(Z, shape + (4, 4)).copy()
        self.cov = np.broadcast_to(cov, shape + (6, 6)).copy()
        self.rejections = np.zeros(shape, dtype=int)

    def _require_initialized(self) -> FloatArray:
        """The current pose; an InputError before ``initialize``."""
        if self.pose is None:
            raise InputError("the filter is not initialized: call initialize(Z, cov) first")
        return self.pose

    def predict(self, U: ArrayLike, cov: ArrayLike) -> None:
        """Propagate with the relative pose U (..., 4, 4) of covariance cov (..., 6, 6)."""
        self._require_initialized()
        U, cov = as_pose(U, "U"), as_covariance(cov, "cov")
        self._predict(U, _se3.adjoint(_se3.inverse(U)), cov)

    def update(self, Z: ArrayLike, cov: ArrayLike, valid: ArrayLike | None = None) -> UpdateInfo:
        """Correct with the absolute pose Z (..., 4, 4), covariance cov (..., 6, 6).

        Parameters
        ----------
        valid : array_like of bool, shape (...), optional
            False where a sequence has no measurement at this step (its Z and
            cov are then ignored and may be NaN).

        Returns
        -------
        UpdateInfo
        """
        Z, cov, has = self._measurement(Z, cov, valid)
        return self._update(Z, cov, has)

    def _measurement(self, Z, cov, valid):
        """Z, cov checked, with the current pose and the identity where ``valid`` is False, and valid (...)."""
        pose = self._require_initialized()
        batch = pose.shape[:-2]
        has = np.ones(batch, bool) if valid is None else np.broadcast_to(np.asarray(valid, bool), batch)
        Z_used = np.where(has[..., None, None], np.asarray(Z, dtype=np.float64), pose)
        cov_used = np.where(has[..., None, None], np.asarray(cov, dtype=np.float64), np.eye(6))
        return as_pose(Z_used, "Z"), as_covariance(cov_used, "cov"), has

    # The steps on checked inputs; a subclass (the UKF) replaces _predict and _correct.

    def _predict(self, U, F, Q):
        self.pose, self.cov = _predict(self.pose, self.cov, U, F, Q)

    def _correct(self, Z, R):
        """The gated correction of the current state: (pose, cov, accepted, nis, residual)."""
        return _update(self.pose, self.cov, Z, R, self._threshold, self.iterations)

    def _update(self, Z, R, valid):
        """The correction, then the rejection count and re-initialization of the sequence policy."""
        pose, P, accepted, nis, r = self._correct(Z, R)
        accepted &= valid
        self.pose = np.where(accepted[..., None, None], pose, self.pose)
        self.cov = np.where(accepted[..., None, None], P, self.cov)
        self.rejections, reset = after_update(self.rejections, valid, accepted, self.reinit_after)
        self.pose = np.where(reset[..., None, None], Z, self.pose)
        self.cov = np.where(reset[..., None, None], R, self.cov)
        return UpdateInfo(accepted, np.where(valid, nis, np.nan), r, reset)
