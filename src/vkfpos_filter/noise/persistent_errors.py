"""Persistent APR errors: how long the APR's errors last, and what the covariances must allow for when the
predictions cannot tell.

Consecutive images give nearly the same APR error. A variogram of the APR against the RPR chain
(:func:`variogram`) shows it: over L frames their difference grows as ``a (1 - phi^L) + c L`` for an
APR error of AR(1) coefficient phi and an RPR drift c a step (:func:`apr_correlation` fits it). Where
the fit resolves phi, :mod:`vkfpos_filter.noise.scales` learns the factors with the persistence allowed for.

Where the APR's errors persist beyond what the predictions resolve
(:func:`vkfpos_filter.noise.scales.learn_scales` returns
``identified=False``), the networks' factors are kept and the filter's covariance is that of white APR
errors: it shrinks with every update, while an APR error ``b`` that persists over the filter's whole
averaging window is not averaged out. With h the identity the filter's steady-state gain to a constant
offset of the measurements is one (the estimate follows the APR's slow part), so to first order its
error is its white-noise error plus ``b``, and the covariance it reports is the consider covariance
(Schmidt 1966) of that unestimated offset, with ``cov(b)`` at most the APR's whole covariance::

    P_k' = P_k + R_j        j: the latest frame <= k with an APR (the first one, for frames before it)

(:func:`persistent_covariance`; an upper bound where part of the APR's error is white). The estimates
are unchanged: this is what their covariances must allow for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..lie import _se3
from ..lie._arrays import transpose
from ..lie.gaussian import CHI2_3_MEDIAN_OVER_MEAN, block_ratios

if TYPE_CHECKING:
    from .._typing import FloatArray

__all__ = [
    "variogram", "apr_correlation", "Correlation", "persistent_covariance", "VARIOGRAM_LAGS", "MIN_PAIRS",
    "CORRELATION_THRESHOLD", "MAX_CORRELATION", "MIN_WINDOWS",
]  # fmt: skip

#: Lags (frames) of the variogram that detects time-correlated APR errors.
VARIOGRAM_LAGS = (1, 2, 3, 5, 8, 13, 21, 34, 55, 89)
#: Fewest frame pairs a lag of the variogram needs.
MIN_PAIRS = 30
#: APR errors count as time-correlated above this AR(1) coefficient (white ones fit 0 to 0.05).
CORRELATION_THRESHOLD = 0.2
#: Persistence up to this AR(1) coefficient can be resolved by the variogram's lags (an inflation of at
#: most (1 + 0.97) / (1 - 0.97) = 66); beyond it the networks' factors are kept.
MAX_CORRELATION = 0.97
#: Correlation lengths the frames must span for persistence to count as resolved.
MIN_WINDOWS = 10


def _chains(U):
    """W_k = U_0 ... U_{k-1} (B, N, 4, 4) of motions (B, N - 1, 4, 4): the RPR chained from frame 0."""
    B, M = U.shape[:2]
    W = np.empty((B, M + 1, 4, 4))
    W[:, 0] = np.eye(4)
    for k in range(M):
        W[:, k + 1] = W[:, k] @ U[:, k]
    return W


def variogram(
    Z: FloatArray,
    R: FloatArray,
    valid: np.ndarray,
    U: FloatArray,
    start: np.ndarray,
    lags: tuple[int, ...] = VARIOGRAM_LAGS,
) -> tuple[FloatArray, np.ndarray, np.ndarray]:
    """How the APR's error against the RPR chain grows with the lag, per block: V (lags, 2), the lags and
    the number of frame pairs of each.

    For frames k and k + L with an APR, ``D = Log((Z_k W_k^-1 W_{k+L})^-1 Z_{k+L})`` is the APR's error
    difference plus the RPR's drift over L steps; normalized by the APRs' covariances
    ``C = Ad R_k Ad^T + R_{k+L}`` (``Ad = Ad((W_k^-1 W_{k+L})^-1)``) its block ratio has mean
    ``V(L) = a (1 - phi^L) + c L`` for an APR error of factor a and AR(1) coefficient phi (white: phi = 0)
    and an RPR drift c per step. Medians over the pairs (over the chi-square(3) median/mean) resist gross
    APR errors. Lags with fewer than ``MIN_PAIRS`` pairs are left out.
    """
    W = _chains(U)
    rows, kept = [], []
    for L in lags:
        if L >= valid.shape[1]:
            break
        pairs = valid[:, :-L] & valid[:, L:] & (np.arange(valid.shape[1] - L)[None, :] >= start[:, None])
        if pairs.sum() < MIN_PAIRS:
            continue
        chain = _se3.inverse(W[:, :-L][pairs]) @ W[:, L:][pairs]
        D = _se3.log(_se3.inverse(Z[:, :-L][pairs] @ chain) @ Z[:, L:][pairs])
        Ad = _se3.adjoint(_se3.inverse(chain))
        C = Ad @ R[:, :-L][pairs] @ transpose(Ad) + R[:, L:][pairs]
        ratios = block_ratios(D[..., :, None] * D[..., None, :], C)
        rows.append(np.median(ratios, axis=0) / CHI2_3_MEDIAN_OVER_MEAN)
        kept.append((L, pairs.sum()))
    lags_pairs = np.array(kept, dtype=float).reshape(-1, 2)
    return np.array(rows).reshape(-1, 2), lags_pairs[:, 0], lags_pairs[:, 1]


class Correlation(NamedTuple):
    """The variogram's fit (:func:`apr_correlation`), per block (translation, rotation).

    Attributes
    ----------
    phi : ndarray of shape (2,)
        AR(1) coefficient of the APR's errors from frame to frame (0: white).
    a : ndarray of shape (2,)
        Factor of the APR's variances (the variogram's plateau); NaN where too few lags have pairs.
    drift : ndarray of shape (2,)
        The RPR chain's drift per step, in units of the APR's variances.
    resolved : bool
        The plateau shows, in both blocks: phi < MAX_CORRELATION, the lags reach the APR's correlation
        length ``3 / (1 - phi)`` (where ``phi^L`` is 0.05) and the RPR's drift over it stays below the
        plateau. Otherwise the APR's persistence and the RPR's drift cannot be told apart from the
        predictions alone.
    windows : float
        How many correlation lengths the frames span (the plateau's height ``a`` is trusted from
        ``MIN_WINDOWS`` on).
    """

    phi: np.ndarray
    a: np.ndarray
    drift: np.ndarray
    resolved: bool
    windows: float = 0.0


def apr_correlation(Z: FloatArray, R: FloatArray, valid: np.ndarray, U: FloatArray, start: np.ndarray) -> Correlation:
    """Fit ``V(L) = a (1 - phi^L) + c L`` to :func:`variogram` (least squares on log V over the lags):
    a :class:`Correlation` (phi = 0, a = NaN and unresolved where fewer than 4 lags have pairs)."""
    from scipy.optimize import least_squares

    V, lags, pairs = variogram(Z, R, valid, U, start)
    phi, a, c = np.zeros(2), np.full(2, np.nan), np.zeros(2)
    if len(lags) < 4:
        return Correlation(phi, a, c, False, 0.0)

    def misfit(x, V_b):
        a_b, phi_b, c_b = np.exp(x[0]), 1.0 / (1.0 + np.exp(-x[1])), np.exp(x[2])
        return np.log(a_b * (1.0 - phi_b**lags) + c_b * lags) - np.log(V_b)  # log V(L) = log(a (1 - phi^L) + c L)

    V = np.maximum(V, 1e-300)
    for b in range(2):
        x = least_squares(misfit, [np.log(V[0, b]), 0.0, np.log(V[0, b]) - 5.0], args=(V[:, b],)).x
        a[b], phi[b], c[b] = np.exp(x[0]), 1.0 / (1.0 + np.exp(-x[1])), np.exp(x[2])
    length = 3.0 / (1.0 - np.minimum(phi, MAX_CORRELATION))  # lags to 95 % of the plateau (phi^L = 0.05)
    resolved = bool(np.all(phi < MAX_CORRELATION) and np.all(length <= lags[-1]) and np.all(c * length < a))
    windows = float(pairs[0] / np.max(length))  # independent stretches the plateau is measured on
    return Correlation(phi, a, c, resolved, windows)


def persistent_covariance(P: FloatArray, R: FloatArray, valid: np.ndarray) -> FloatArray:
    """The covariances of estimates whose APR errors persist beyond what the predictions resolve:
    ``P_k + R_j`` (module notes).

    Parameters
    ----------
    P : ndarray of shape (B, N, 6, 6)
        The filter's (or the smoother's) covariances.
    R : ndarray of shape (B, N, 6, 6)
        The APR's tangent covariances as the filter used them (factors applied); rows of frames without
        an APR are not read.
    valid : ndarray of bool, shape (B, N)
        Frames with an APR (each sequence has one at least).

    Returns
    -------
    ndarray of shape (B, N, 6, 6)
    """
    N = valid.shape[1]
    latest = np.maximum.accumulate(np.where(valid, np.arange(N), -1), axis=1)  # the latest frame <= k with one
    latest = np.where(latest < 0, np.argmax(valid, axis=1)[:, None], latest)
    return P + np.take_along_axis(R, latest[:, :, None, None], axis=1)
