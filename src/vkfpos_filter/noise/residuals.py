"""The E-step of learning the noise: the smoother's lag-one covariances, the normalized expected squared
residuals of the smoothed states, and the forward pass's likelihood (the equations are in
:mod:`vkfpos_filter.noise.scales`; the kernels mirror them in :mod:`vkfpos_filter._kernels.noise`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..filtering.smoother import gains
from ..lie import _se3
from ..lie._arrays import transpose
from ..lie.gaussian import block_ratios

if TYPE_CHECKING:
    from .._typing import FloatArray
    from ..filtering.forward import ForwardPass

__all__ = ["cross_covariances", "residual_ratios", "log_likelihood"]


def cross_covariances(
    X: FloatArray,
    Xs: FloatArray,
    Ps: FloatArray,
    X_prior: FloatArray,
    P: FloatArray,
    P_prior: FloatArray,
    F: FloatArray,
) -> FloatArray:
    """The smoother's lag-one covariances ``C_k = cov(delta_{k+1}, delta_k) = Ps_{k+1} A_k^T``.

    ``A_k = Jr(d_k) G_k Jr^-1(Delta_k)`` carries the gain between the charts of the smoothed poses
    (:mod:`vkfpos_filter.filtering.smoother`): ``d_k = Log(X_k^-1 Xs_k)``, ``Delta_k = Log((X^-_{k+1})^-1 Xs_{k+1})``.
    Shapes as :func:`vkfpos_filter.filtering.smoother.rts_smooth` (..., N, ...); returns (..., N - 1, 6, 6).
    """

    G = gains(P, P_prior, F)
    d = _se3.log(_se3.inverse(X[..., :-1, :, :]) @ Xs[..., :-1, :, :])
    Delta = _se3.log(_se3.inverse(X_prior[..., 1:, :, :]) @ Xs[..., 1:, :, :])
    A = _se3.jr(d) @ G @ _se3.jr_inv(Delta)
    return Ps[..., 1:, :, :] @ transpose(A)


def residual_ratios(
    Z: FloatArray, R: FloatArray, U: FloatArray, Q: FloatArray, Xs: FloatArray, Ps: FloatArray, C: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Normalized expected squared residuals of the smoothed states (module equations).

    Parameters
    ----------
    Z, R : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        APR poses and the networks' tangent covariances (unscaled).
    U, Q : ndarray of shape (B, N - 1, 4, 4), (B, N - 1, 6, 6)
        RPR motions and covariances (unscaled).
    Xs, Ps : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        Smoothed states.
    C : ndarray of shape (B, N - 1, 6, 6)
        :func:`cross_covariances`.

    Returns
    -------
    apr : ndarray of shape (B, N, 2)
        ``tr(R_bb^-1 E[v v^T]_bb) / 3`` per frame and block (1 on average when R is right).
    rpr : ndarray of shape (B, N - 1, 2)
        The same for the RPR.
    """
    e = _se3.log(_se3.inverse(Z) @ Xs)
    Jv = _se3.jr_inv(e)
    Ev = e[..., :, None] * e[..., None, :] + Jv @ Ps @ transpose(Jv)
    M = _se3.inverse(Xs[..., :-1, :, :]) @ Xs[..., 1:, :, :]
    m = _se3.log(_se3.inverse(U) @ M)
    Jw = _se3.jr_inv(m)
    D = _se3.adjoint(_se3.inverse(M))
    CDt = C @ transpose(D)
    eta = Ps[..., 1:, :, :] + D @ Ps[..., :-1, :, :] @ transpose(D) - CDt - transpose(CDt)
    Ew = m[..., :, None] * m[..., None, :] + Jw @ eta @ transpose(Jw)
    return block_ratios(Ev, R), block_ratios(Ew, Q)


def log_likelihood(forward: ForwardPass, Z: FloatArray, R: FloatArray, threshold: float) -> float:
    """The forward pass's log-likelihood of the APR measurements, up to a constant, with the gate's
    rejections counted at the gate (a Huber-like bound, so that passes that reject different frames
    compare): ``-1/2 sum_k (min(NIS_k, threshold) + log det S_k)``, ``S_k = H P^- H^T + R``, ``H = Jl^-1(r)``.

    Z, R are the APR's poses and the tangent covariances the pass used, (B, N, ...); frames without a
    tried update (NaN NIS) do not count.
    """
    tried = np.isfinite(forward.nis)
    X_prior, P_prior = np.asarray(forward.X_prior), np.asarray(forward.P_prior)  # a pass that kept them
    r = _se3.log(_se3.inverse(X_prior[tried]) @ Z[tried])
    H = _se3.jl_inv(r)
    S = H @ P_prior[tried] @ transpose(H) + R[tried]
    _, log_det = np.linalg.slogdet(S)
    return float(-0.5 * np.sum(np.minimum(forward.nis[tried], threshold) + log_det))
