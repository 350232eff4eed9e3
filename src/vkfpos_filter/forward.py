"""The forward pass over whole sequences: its result type and the sequence policy, written once.

The policy: each sequence starts at its first frame with an APR (frames before it wait there and are
back-filled later by dead-reckoning); every later frame is predicted with the RPR and, where it has an
APR, corrected, subject to the chi-square gate; after ``reinit_after`` consecutive rejections the filter
restarts from the APR (:meth:`vkfpos_filter.ekf.EKF.update`). :func:`forward_pass` runs any filter of
the :class:`~vkfpos_filter.ekf.EKF` interface under it (the numpy EKF, the UKF); the compiled kernel
(:mod:`vkfpos_filter._kernels.ekf`) runs the same policy inline and is tested against this function.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from ._typing import FloatArray

__all__ = ["ForwardPass", "forward_pass"]


class ForwardPass(NamedTuple):
    """A forward pass over B sequences of N frames, batch-major.

    Attributes
    ----------
    X, P : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        Filtered poses and covariances (right tangent, (rho, theta)).
    nis : ndarray of shape (B, N)
        NIS of each APR update (NaN where none was tried).
    accepted : ndarray of bool, shape (B, N)
        The APR of the frame was applied (true at the start frame).
    X_prior, P_prior : ndarray of shape (B, N, 4, 4), (B, N, 6, 6), or None
        Predictions, for the smoother (index 0 and frames up to the start hold the start state).
    start : ndarray of int, shape (B,)
        First frame with an APR.
    """

    X: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    X_prior: np.ndarray
    P_prior: np.ndarray
    start: np.ndarray


def forward_pass(
    make_filter: Callable[[], Any], Z: FloatArray, R: FloatArray, valid: np.ndarray, U: FloatArray, Q: FloatArray
) -> ForwardPass:
    """Run one filter per sequence under the sequence policy.

    Parameters
    ----------
    make_filter : callable
        Returns a fresh filter with ``initialize``, ``predict``, ``update``, ``pose``, ``cov``
        (:class:`~vkfpos_filter.ekf.EKF` or :class:`~vkfpos_filter.ukf.UnscentedSE3Filter`).
    Z, R : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        APR poses and tangent covariances (ignored where not valid).
    valid : ndarray of bool, shape (B, N)
        Frames with an APR; each sequence needs at least one.
    U, Q : ndarray of shape (B, N - 1, 4, 4), (B, N - 1, 6, 6)
        RPR motions k -> k + 1 and their tangent covariances.

    Returns
    -------
    ForwardPass
    """
    B, N = valid.shape
    start = np.argmax(valid, axis=1)
    X, P = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    X_prior, P_prior = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    nis, accepted = np.full((B, N), np.nan), np.zeros((B, N), bool)
    for b in range(B):
        f = make_filter()
        f.initialize(Z[b, start[b]], R[b, start[b]])
        accepted[b, start[b]] = True
        for k in range(N):
            if k > start[b]:
                f.predict(U[b, k - 1], Q[b, k - 1])
            X_prior[b, k], P_prior[b, k] = f.pose, f.cov
            if k > start[b] and valid[b, k]:
                info = f.update(Z[b, k], R[b, k])
                accepted[b, k], nis[b, k] = info.accepted, info.nis
            X[b, k], P[b, k] = f.pose, f.cov
    return ForwardPass(X, P, nis, accepted, X_prior, P_prior, start)
