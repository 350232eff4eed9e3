"""The RTS recursions compiled: the mirror of :func:`vkfpos_filter.smoother.rts_smooth`.

The gains depend only on the forward pass and are computed for all frames at once in numpy
(:func:`vkfpos_filter.smoother.gains`); the mean and covariance recursions run here, frame by frame.
``tests/test_kernels.py`` checks the result against the numpy smoother to 1e-10.
"""

import numpy as np
from numba import njit

from .. import _se3
from ..smoother import GROWTH_BOUND, gains
from .lie import exp, jr, jr_inv, log
from .linalg import is_positive_definite, mm, mv
from .memory import copy_into


def rts_smooth(X, P, X_prior, P_prior, F, Q):
    """:func:`vkfpos_filter.smoother.rts_smooth` (same arguments and results), compiled."""
    N = X.shape[-3]
    if N < 2:
        return X.copy(), P.copy()
    batch = X.shape[:-3]
    flat = (int(np.prod(batch, dtype=int)), N)

    def plain(a, n):
        return np.ascontiguousarray(a.reshape((flat[0], n) + a.shape[-2:]))

    X_prior_inv = _se3.inverse(X_prior[..., 1:, :, :])
    G = gains(P, P_prior, F)
    Xs, Ps = _rts_backward(
        plain(X, N), plain(P, N), plain(X_prior_inv, N - 1), plain(G, N - 1), plain(F, N), plain(Q, N)
    )
    return Xs.reshape(X.shape), Ps.reshape(P.shape)


@njit(cache=True)
def _rts_backward(X, P, X_prior_inv, G, F, Q):
    """The mean and covariance recursions over batch-major (B, N, ...) arrays; X_prior_inv[b, k] and
    G[b, k] belong to the step k+1 -> k, F[b, k] and Q[b, k] to the motion into frame k."""
    B, N = X.shape[0], X.shape[1]
    Xs, Ps = X.copy(), P.copy()
    for b in range(B):
        for k in range(N - 2, -1, -1):
            Delta = log(mm(X_prior_inv[b, k], Xs[b, k + 1]))  # Log((X^-_{k+1})^-1 Xs_{k+1})
            d = mv(G[b, k], Delta)  # d_k = G_k Delta
            copy_into(mm(X[b, k], exp(d)), Xs[b, k])  # Xs_k = X_k Exp(d_k)
            Jr_d = jr(d)
            A = mm(mm(Jr_d, G[b, k]), jr_inv(Delta))  # Jr(d_k) G_k Jr^-1(Delta)
            I_GF = np.eye(6) - mm(G[b, k], F[b, k + 1])
            conditional = mm(mm(I_GF, P[b, k]), I_GF.T) + mm(mm(G[b, k], Q[b, k + 1]), G[b, k].T)  # B_k, Joseph
            Bk = mm(mm(Jr_d, conditional), Jr_d.T)  # Jr(d_k) B_k Jr(d_k)^T
            Ps_k = mm(mm(A, Ps[b, k + 1]), A.T) + Bk
            Ps_k = 0.5 * (Ps_k + Ps_k.T)
            U = mm(mm(Jr_d, P[b, k]), Jr_d.T)  # the filtered covariance at Xs_k
            U = 0.5 * (U + U.T)
            if is_positive_definite(Ps_k) and is_positive_definite(GROWTH_BOUND * U - Ps_k):
                copy_into(Ps_k, Ps[b, k])
            elif is_positive_definite(U):  # the transports failed (see vkfpos_filter.smoother): the filtered
                copy_into(U, Ps[b, k])  # covariance, carried to Xs_k
            else:
                copy_into(P[b, k], Ps[b, k])
    return Xs, Ps
