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

from . import _se3
from ._arrays import as_float_array, as_pose
from ._typing import ArrayLike, FloatArray
from .errors import InputError
from .noise import DEFAULT_EM_ITERATIONS, NoiseScales, scale_blocks

__all__ = [
    "EKF", "UpdateInfo", "predict", "update", "gate_threshold", "check_gate", "DEFAULT_GATE", "DEFAULT_REINIT_AFTER",
]  # fmt: skip

#: Default chi-square gate probability. A consistent APR is rejected on 0.1 % of
#: the frames, while errors beyond ~4.7 sigma (NIS > 22.5) are refused.
DEFAULT_GATE = 0.999
#: Default number of consecutive rejected APR updates after which the filter is
#: re-initialized from the APR (a third of a second at 30 fps).
DEFAULT_REINIT_AFTER = 10
#: The iterated update stops when no component of the correction moves by more than this.
ITERATION_TOL = 1e-12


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


def check_gate(probability: float | None) -> None:
    """Raise an InputError unless ``probability`` is None (no gate) or in (0, 1)."""
    if probability is not None and not 0.0 < probability < 1.0:
        raise InputError(f"gate probability must lie in (0, 1), got {probability}")


def gate_threshold(probability: float | None) -> float:
    """NIS threshold of a chi-square gate with 6 dof (inf when ``probability`` is None)."""
    check_gate(probability)
    if probability is None:
        return np.inf
    from ._chi2 import ppf  # scipy.special: imported when a filter first needs it

    return float(ppf(probability, 6))


def _transpose(A):
    return np.swapaxes(A, -1, -2)


def _symmetric(P):
    return 0.5 * (P + _transpose(P))


def _predict(X, P, U, F, Q):
    X_prior = X @ U  # X^- = X U
    P_prior = F @ P @ _transpose(F) + Q  # P^- = F P F^T + Q
    return X_prior, _symmetric(P_prior)


def _gain(P, H, R):
    S = H @ P @ _transpose(H) + R  # S = H P H^T + R
    K = _transpose(np.linalg.solve(S, H @ P))  # K = P H^T S^-1  (S, P symmetric)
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
    P_post = I_KH @ P @ _transpose(I_KH) + K @ R @ _transpose(K)  # Joseph form
    J = _se3.jr(delta)  # Jr(delta)
    P_post = _symmetric(J @ P_post @ _transpose(J))  # reset to the chart of X^- Exp(delta)
    X_post = X @ _se3.exp(delta)  # X = X^- Exp(delta)
    X_out = np.where(accepted[..., None, None], X_post, X)
    P_out = np.where(accepted[..., None, None], P_post, P)
    return X_out, P_out, accepted, nis, r


def _as_covariance(C: ArrayLike, name: str) -> FloatArray:
    C = as_float_array(C, name, (6, 6))
    if np.abs(C - _transpose(C)).max(initial=0.0) > 1e-9 * max(1.0, np.abs(C).max(initial=0.0)):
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
    return _predict(X, _as_covariance(P, "P"), U, _se3.adjoint(_se3.inverse(U)), _as_covariance(Q, "Q"))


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
        X, _as_covariance(P, "P"), Z, _as_covariance(R, "R"), gate_threshold(gate), int(iterations)
    )
    return X_post, P_post, UpdateInfo(accepted, nis, r, np.zeros_like(accepted))


class EKF:
    """SE(3) error-state EKF: RPR as control, APR as measurement (see module notes).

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
    noise : {"fixed", "adaptive"}
        "fixed" takes every Q and R as given. "adaptive" learns factors on their
        translation and rotation blocks (:mod:`vkfpos_filter.noise`) as
        :func:`vkfpos_filter.fusion.filter_sequence` does with ``noise="adaptive"``:
        at frames 40, 80, 160, ... it fits them on the frames before, refilters
        those frames with them and goes on; its estimates then equal that
        function's on the same inputs. A frame is a ``predict`` and an ``update``
        (``valid`` False or a second ``predict`` where it has no APR); the inputs
        so far are kept. Where a refit leaves the APR's persistence unresolved
        (``scales.identified`` False), ``cov`` stays the filter's own; that function
        reports it widened (:func:`vkfpos_filter.noise.persistent_covariance`).
    em_iterations : int
        At most this many EM steps a refit (``noise="adaptive"``).

    Attributes
    ----------
    pose : ndarray of shape (..., 4, 4)
        Current estimate of T_wc.
    cov : ndarray of shape (..., 6, 6)
        Its covariance in the right tangent (rho, theta).
    scales : vkfpos_filter.noise.NoiseScales or None
        The factors of the last refit (``noise="adaptive"``; None before the first).

    Examples
    --------
    >>> ekf = EKF()
    >>> ekf.initialize(Z0, R0)
    >>> ekf.predict(U1, Q1)
    >>> info = ekf.update(Z1, R1)
    """

    def __init__(
        self, *, gate: float | None = DEFAULT_GATE, reinit_after: int | None = DEFAULT_REINIT_AFTER,
        iterations: int = 1, noise: str = "fixed", em_iterations: int = DEFAULT_EM_ITERATIONS,
    ) -> None:  # fmt: skip
        if reinit_after is not None and int(reinit_after) < 1:
            raise InputError(f"`reinit_after` must be >= 1 or None, got {reinit_after}")
        if int(iterations) < 1:
            raise InputError(f"`iterations` must be >= 1, got {iterations}")
        if noise not in ("fixed", "adaptive"):
            raise InputError(f"unknown noise model {noise!r}; choose one of fixed, adaptive")
        if int(em_iterations) < 1:
            raise InputError(f"`em_iterations` must be >= 1, got {em_iterations}")
        self.gate = gate
        self.reinit_after = reinit_after
        self.iterations = int(iterations)
        self.noise = noise
        self.em_iterations = int(em_iterations)
        self._threshold = gate_threshold(gate)
        self.pose: FloatArray | None = None
        self.cov: FloatArray | None = None
        self.scales: NoiseScales | None = None
        self._rejections: np.ndarray | None = None
        self._history: _History | None = None

    def __repr__(self) -> str:
        state = "not initialized" if self.pose is None else f"batch {self.pose.shape[:-2]}"
        settings = f"gate={self.gate}, reinit_after={self.reinit_after}, iterations={self.iterations}"
        return f"EKF({settings}, noise={self.noise!r}; {state})"

    def initialize(self, Z: ArrayLike, cov: ArrayLike) -> None:
        """Start from a pose (..., 4, 4) with covariance (..., 6, 6); the leading axes set the batch."""
        Z = as_pose(Z, "Z")
        cov = _as_covariance(cov, "cov")
        shape = np.broadcast_shapes(Z.shape[:-2], cov.shape[:-2])
        self.pose = np.broadcast_to(Z, shape + (4, 4)).copy()
        self.cov = np.broadcast_to(cov, shape + (6, 6)).copy()
        self._rejections = np.zeros(shape, dtype=int)
        self.scales = None
        if self.noise == "adaptive":
            self._history = _History(self.pose, self.cov)

    def _require_initialized(self) -> FloatArray:
        """The current pose; an InputError before ``initialize``."""
        if self.pose is None:
            raise InputError("the filter is not initialized: call initialize(Z, cov) first")
        return self.pose

    def predict(self, U: ArrayLike, cov: ArrayLike) -> None:
        """Propagate with the relative pose U (..., 4, 4) of covariance cov (..., 6, 6)."""
        pose = self._require_initialized()
        U, cov = as_pose(U, "U"), _as_covariance(cov, "cov")
        if self._history is not None:
            U, cov = np.broadcast_to(U, pose.shape), np.broadcast_to(cov, pose.shape[:-2] + (6, 6))
            if self._history.needs_update:  # the frame before had no APR
                no_apr = np.zeros(pose.shape[:-2], bool)
                self._history.add_measurement(pose, np.broadcast_to(np.eye(6), cov.shape), no_apr)
            if self._history.frames in self._history.refits:
                self._refit()
            self._history.add_motion(U, cov)
            cov = scale_blocks(cov, self._history.factors[1])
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
        pose = self._require_initialized()
        batch = pose.shape[:-2]
        has = np.ones(batch, bool) if valid is None else np.broadcast_to(np.asarray(valid, bool), batch)
        Z_used = np.where(has[..., None, None], np.asarray(Z, dtype=np.float64), pose)
        cov_used = np.where(has[..., None, None], np.asarray(cov, dtype=np.float64), np.eye(6))
        Z_used, cov_used = as_pose(Z_used, "Z"), _as_covariance(cov_used, "cov")
        if self._history is not None:
            if not self._history.needs_update:
                raise InputError("with noise='adaptive' each frame takes one predict, then at most one update")
            self._history.add_measurement(Z_used, cov_used, has)
            cov_used = scale_blocks(cov_used, self._history.factors[0])
        return self._update(Z_used, cov_used, has)

    def _refit(self):
        """Learn the factors on the frames before this one (as filter_sequence's causal refits), refilter them
        with the factors and take up the state of their last frame."""
        from ._backends import choose
        from .fusion import _learned_tangent_scales, _refit_priors
        from .options import FilterOptions

        history, batch = self._history, self.pose.shape[:-2]
        Z, R, valid, U, Q = history.arrays()
        options = FilterOptions(gate=self.gate, reinit_after=self.reinit_after, iterations=self.iterations,
                                em_iterations=self.em_iterations)  # fmt: skip
        backend, priors = choose(), _refit_priors(history.factors, self.scales)
        self.scales = _learned_tangent_scales(Z, R, valid, U, Q, options, backend, *priors)
        history.factors = (self.scales.apr, self.scales.rpr)
        passed = backend.tangent_forward(Z, scale_blocks(R, self.scales.apr), valid, U,
                                         scale_blocks(Q, self.scales.rpr), options)  # fmt: skip
        self.pose = passed.X[:, -1].reshape(batch + (4, 4))
        self.cov = passed.P[:, -1].reshape(batch + (6, 6))
        last = passed.X.shape[1] - 1 - np.argmax(passed.accepted[:, ::-1], axis=1)  # each sequence's last update
        after = np.arange(passed.X.shape[1]) > last[:, None]
        rejections = np.sum(valid & ~passed.accepted & after, axis=1)  # consecutive, since it
        self._rejections = (rejections % self.reinit_after if self.reinit_after else rejections).reshape(batch)

    # Unchecked steps, for callers that validated whole sequences up front.

    def _predict(self, U, F, Q):
        self.pose, self.cov = _predict(self.pose, self.cov, U, F, Q)

    def _correct(self, Z, R):
        """The gated correction of the current state: (pose, cov, accepted, nis, residual)."""
        return _update(self.pose, self.cov, Z, R, self._threshold, self.iterations)

    def _update(self, Z, R, valid):
        pose, P, accepted, nis, r = self._correct(Z, R)
        accepted &= valid
        self.pose = np.where(accepted[..., None, None], pose, self.pose)
        self.cov = np.where(accepted[..., None, None], P, self.cov)
        reinitialized = self._recover(valid, accepted, Z, R)
        return UpdateInfo(accepted, np.where(valid, nis, np.nan), r, reinitialized)

    def _recover(self, valid, accepted, Z, R):
        self._rejections = np.where(accepted, 0, self._rejections + (valid & ~accepted))
        if self.reinit_after is None:
            return np.zeros_like(accepted)
        reset = self._rejections >= self.reinit_after
        self.pose = np.where(reset[..., None, None], Z, self.pose)
        self.cov = np.where(reset[..., None, None], R, self.cov)
        self._rejections = np.where(reset, 0, self._rejections)
        return reset


class _History:
    """The inputs an adaptive :class:`EKF` has taken so far, unscaled: one APR row a frame (Z, R, valid) and
    one motion (U, Q) between frames; its factors (translation, rotation) on R and Q; and the frames at
    which it refits them."""

    def __init__(self, Z, R):
        from .fusion import _refit_frames

        self.Z, self.R, self.valid = [Z.copy()], [R.copy()], [np.ones(Z.shape[:-2], bool)]
        self.U, self.Q = [], []
        self.factors = ((1.0, 1.0), (1.0, 1.0))
        self.refits = set(_refit_frames(2**62))

    @property
    def frames(self):
        """Frames with their APR row (the first one's: the initial state)."""
        return len(self.Z)

    @property
    def needs_update(self):
        """The last motion's frame has no APR row yet."""
        return len(self.U) == len(self.Z)

    def add_motion(self, U, Q):
        self.U.append(U.copy())
        self.Q.append(Q.copy())

    def add_measurement(self, Z, R, valid):
        self.Z.append(Z.copy())
        self.R.append(R.copy())
        self.valid.append(np.asarray(valid, bool).copy())

    def arrays(self):
        """Z, R, valid (B, n, ...) of the n frames and U, Q (B, n - 1, ...) between them, C-contiguous."""
        B = self.valid[0].size

        def stacked(rows, tail):
            return np.ascontiguousarray(np.stack(rows, axis=-len(tail) - 1).reshape((B, len(rows)) + tail))

        n = self.frames
        return (stacked(self.Z, (4, 4)), stacked(self.R, (6, 6)), stacked(self.valid, ()),
                stacked(self.U[: n - 1], (4, 4)), stacked(self.Q[: n - 1], (6, 6)))  # fmt: skip
