"""The RTS recursions compiled: the mirror of :func:`vkfpos_filter.filtering.smoother.rts_smooth`.

The gains depend only on the forward pass and are computed for all frames at once in numpy
(:func:`vkfpos_filter.filtering.smoother.gains`); the mean and covariance recursions run here, frame by frame.
``tests/kernels/test_kernels.py`` checks the result against the numpy smoother to 1e-10.
"""

import numpy as np
from numba import njit

from ..filtering.smoother import GROWTH_BOUND, gains
from ..lie import _se3
from .lie import compose_into, exp_into, inverse_into, jr_into, jr_inv_into, log_into
from .linalg import dot, is_positive_definite, matmul6, matmul6_transposed
from .memory import copy_into


def rts_smooth(X, P, X_prior, P_prior, F, Q):
    """:func:`vkfpos_filter.filtering.smoother.rts_smooth` (same arguments and results), compiled."""
    N = X.shape[-3]
    if N < 2:
        return X.copy(), P.copy()
    batch = X.shape[:-3]
    flat = (int(np.prod(batch, dtype=int)), N)

    def plain(a, n):
        return np.ascontiguousarray(a.reshape((flat[0], n) + a.shape[-2:]))

    X_prior_inv = _se3.inverse(X_prior[..., 1:, :, :])
    G = gains(P, P_prior, F)
    Xs, Ps = rts_backward(
        plain(X, N), plain(P, N), plain(X_prior_inv, N - 1), plain(G, N - 1), plain(F, N), plain(Q, N)
    )
    return Xs.reshape(X.shape), Ps.reshape(P.shape)


@njit(cache=True, nogil=True)
def rts_backward(X, P, X_prior_inv, G, F, Q):
    """:func:`backward_into` over batch-major (B, N, ...) arrays: the smoothed (Xs, Ps)."""
    Xs, Ps = np.empty_like(X), np.empty_like(P)
    for b in range(X.shape[0]):
        backward_into(X[b], P[b], X_prior_inv[b], G[b], F[b], Q[b], Xs[b], Ps[b])
    return Xs, Ps


@njit(cache=True)
def backward_into(X, P, X_prior_inv, G, F, Q, Xs, Ps):
    """The mean and covariance recursions over one sequence (N, ...), into Xs, Ps; X_prior_inv[k] and G[k]
    belong to the step k+1 -> k, F[k] and Q[k] to the motion into frame k."""
    N = X.shape[0]
    m6, v6, m4, m3 = np.empty((11, 6, 6)), np.empty((2, 6)), np.empty((2, 4, 4)), np.empty((4, 3, 3))
    I_GF, A, C, Bk, Ps_k, U, Jr_d, Jr_inv, T1, T2, W = (m6[0], m6[1], m6[2], m6[3], m6[4], m6[5], m6[6], m6[7],
                                                       m6[8], m6[9], m6[10])  # fmt: skip
    Delta, d = v6[0], v6[1]
    E, Exp_d = m4[0], m4[1]
    copy_into(X[N - 1], Xs[N - 1])
    copy_into(P[N - 1], Ps[N - 1])
    for k in range(N - 2, -1, -1):
        Gk = G[k]
        compose_into(X_prior_inv[k], Xs[k + 1], E)
        log_into(E, Delta)  # Delta = Log((X^-_{k+1})^-1 Xs_{k+1})
        for i in range(6):
            d[i] = dot(Gk[i], Delta)  # d_k = G_k Delta
        exp_into(d, Exp_d)
        compose_into(X[k], Exp_d, Xs[k])  # Xs_k = X_k Exp(d_k)
        jr_into(d, Jr_d, m3)
        jr_inv_into(Delta, Jr_inv, m3)
        matmul6(Jr_d, Gk, T1)
        matmul6(T1, Jr_inv, A)  # A = Jr(d_k) G_k Jr^-1(Delta)
        matmul6(Gk, F[k + 1], T1)
        for i in range(6):
            for j in range(6):
                I_GF[i, j] = (1.0 if i == j else 0.0) - T1[i, j]
        matmul6(I_GF, P[k], T1)
        matmul6_transposed(T1, I_GF, C)
        matmul6(Gk, Q[k + 1], T1)
        matmul6_transposed(T1, Gk, T2)
        for i in range(6):
            for j in range(6):
                C[i, j] += T2[i, j]  # B_k = (I - G F) P (I - G F)^T + G Q G^T (Joseph form)
        matmul6(Jr_d, C, T1)
        matmul6_transposed(T1, Jr_d, Bk)  # Jr(d_k) B_k Jr(d_k)^T
        matmul6(A, Ps[k + 1], T1)
        matmul6_transposed(T1, A, T2)
        matmul6(Jr_d, P[k], T1)
        matmul6_transposed(T1, Jr_d, W)  # the filtered covariance at Xs_k
        for i in range(6):
            for j in range(6):
                Ps_k[i, j] = 0.5 * ((T2[i, j] + Bk[i, j]) + (T2[j, i] + Bk[j, i]))  # A Ps_{k+1} A^T + B_k
                U[i, j] = 0.5 * (W[i, j] + W[j, i])
        for i in range(6):
            for j in range(6):
                T1[i, j] = GROWTH_BOUND * U[i, j] - Ps_k[i, j]
        if is_positive_definite(Ps_k) and is_positive_definite(T1):
            copy_into(Ps_k, Ps[k])
        elif is_positive_definite(U):  # the transports failed (see vkfpos_filter.filtering.smoother): the filtered
            copy_into(U, Ps[k])  # covariance, carried to Xs_k
        else:
            copy_into(P[k], Ps[k])


@njit(cache=True)
def window_into(X, P, X_prior, P_prior, F, Q, X_prior_inv, G, k, lag, Xs, Ps):
    """One step of the fixed-lag smoother of :class:`vkfpos_filter.localization.localizer.Localizer`, over
    mirrored rings
    (2C, ...) whose slot j = k % C holds frame k, just filtered: mirror it to j + C (so that any C consecutive
    slots hold C consecutive frames), keep the gain G_{k-1} of :func:`vkfpos_filter.filtering.smoother.gains` and the
    inverse prior of the step into frame k at its slots, and for k >= lag run :func:`backward_into` over
    frames k - lag .. k into Xs, Ps (lag + 1, ...)."""
    C = X.shape[0] // 2
    j = k % C
    for ring in (X, X_prior):
        copy_into(ring[j], ring[j + C])
    for ring in (P, P_prior, F, Q):
        copy_into(ring[j], ring[j + C])
    if k > 0:
        previous, current = j + C - 1, j + C  # frames k - 1 and k, side by side
        FP = np.empty((6, 6))
        matmul6(F[current], P[previous], FP)
        GT = np.linalg.solve(P_prior[current], FP)  # ((P^-_k)^-1 F_k P_{k-1})^T = G_{k-1}
        for i in range(6):
            for m in range(6):
                G[j, i, m] = G[j + C, i, m] = GT[m, i]
        inverse_into(X_prior[j], X_prior_inv[j])
        copy_into(X_prior_inv[j], X_prior_inv[j + C])
    if k >= lag:
        s = (k - lag) % C
        backward_into(X[s : s + lag + 1], P[s : s + lag + 1], X_prior_inv[s + 1 : s + lag + 1],
                      G[s + 1 : s + lag + 1], F[s : s + lag + 1], Q[s : s + lag + 1], Xs, Ps)  # fmt: skip
