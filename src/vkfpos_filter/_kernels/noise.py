"""The E-step of the learned noise compiled: the mirrors of :func:`vkfpos_filter.noise.residuals.cross_covariances`,
:func:`~vkfpos_filter.noise.residuals.residual_ratios` and :func:`~vkfpos_filter.noise.residuals.log_likelihood`
(same arguments
and results; ``tests/kernels/test_kernels.py`` checks them against those to 1e-10). In numpy they took three
quarters of an adaptive run's time beside the compiled filter and smoother passes.
"""

import numpy as np
from numba import njit

from .lie import adjoint_inv_into, compose_into, inverse_into, jl_inv_into, jr_into, jr_inv_into, log_into
from .linalg import cholesky, cholesky_solve_into, matmul6, matmul6_transposed


def _plain(a, batch):
    """a (..., n, r, c) as one C-contiguous (B, n, r, c) block."""
    return np.ascontiguousarray(a.reshape((batch,) + a.shape[-3:]))


def _batch(a):
    return int(np.prod(a.shape[:-3], dtype=int))


def cross_covariances(X, Xs, Ps, X_prior, P, P_prior, F):
    """:func:`vkfpos_filter.noise.residuals.cross_covariances`, compiled: (..., N - 1, 6, 6)."""
    B, N = _batch(X), X.shape[-3]
    C = np.empty((B, N - 1, 6, 6))
    arrays = (X, Xs, Ps, X_prior, P, P_prior, F)
    _cross_covariances_into(*(_plain(np.asarray(a, dtype=np.float64), B) for a in arrays), C)
    return C.reshape(X.shape[:-3] + (N - 1, 6, 6))


@njit(cache=True, nogil=True)
def _cross_covariances_into(X, Xs, Ps, X_prior, P, P_prior, F, C):
    """C_k = Ps_{k+1} A_k^T, A_k = Jr(d_k) G_k Jr^-1(Delta_k), G_k = P_k F_{k+1}^T (P^-_{k+1})^-1
    (the smoother's gain, :func:`vkfpos_filter.filtering.smoother.gains`), over (B, N, ...) arrays, into C
    (B, N - 1, 6, 6)."""
    m4, m6, v6, m3 = np.empty((2, 4, 4)), np.empty((6, 6, 6)), np.empty((3, 6)), np.empty((4, 3, 3))
    T_inv, E = m4[0], m4[1]
    Jr_d, Jr_inv, T1, A, G, L = m6[0], m6[1], m6[2], m6[3], m6[4], m6[5]
    d, Delta, inv_diag = v6[0], v6[1], v6[2]
    for b in range(X.shape[0]):
        for k in range(X.shape[1] - 1):
            matmul6(F[b, k + 1], P[b, k], T1)
            cholesky(P_prior[b, k + 1], L, inv_diag)
            cholesky_solve_into(L, inv_diag, T1)  # (P^-_{k+1})^-1 F_{k+1} P_k = G_k^T
            for i in range(6):
                for j in range(6):
                    G[i, j] = T1[j, i]
            inverse_into(X[b, k], T_inv)
            compose_into(T_inv, Xs[b, k], E)
            log_into(E, d)  # d_k = Log(X_k^-1 Xs_k)
            inverse_into(X_prior[b, k + 1], T_inv)
            compose_into(T_inv, Xs[b, k + 1], E)
            log_into(E, Delta)  # Delta_k = Log((X^-_{k+1})^-1 Xs_{k+1})
            jr_into(d, Jr_d, m3)
            jr_inv_into(Delta, Jr_inv, m3)
            matmul6(Jr_d, G, T1)
            matmul6(T1, Jr_inv, A)
            matmul6_transposed(Ps[b, k + 1], A, C[b, k])


def residual_ratios(Z, R, U, Q, Xs, Ps, C):
    """:func:`vkfpos_filter.noise.residuals.residual_ratios`, compiled: apr (B, N, 2), rpr (B, N - 1, 2)."""
    B, N = Z.shape[:2]
    apr, rpr = np.empty((B, N, 2)), np.empty((B, N - 1, 2))
    arrays = (Z, R, U, Q, Xs, Ps, C)
    _residual_ratios_into(*(np.ascontiguousarray(a, dtype=np.float64) for a in arrays), apr, rpr)
    return apr, rpr


@njit(cache=True)
def _block_ratios_into(E, C, out):
    """out[i] = tr(C_bb^-1 E_bb) / 3 for the translation (i = 0) and rotation (i = 1) 3x3 blocks, by a 3x3
    Cholesky factor of C_bb (6x6 E and C; C symmetric positive definite)."""
    L, y = np.empty((3, 3)), np.empty(3)
    for i in range(2):
        o = 3 * i
        for r in range(3):
            for c in range(r + 1):
                acc = C[o + r, o + c]
                for m in range(c):
                    acc -= L[r, m] * L[c, m]
                L[r, c] = np.sqrt(acc) if r == c else acc / L[c, c]
        trace = 0.0
        for j in range(3):  # column j of C_bb^-1 E_bb: L y = E_bb[:, j], then L^T x = y; add x[j]
            for r in range(3):
                acc = E[o + r, o + j]
                for m in range(r):
                    acc -= L[r, m] * y[m]
                y[r] = acc / L[r, r]
            for r in range(2, -1, -1):
                acc = y[r]
                for m in range(r + 1, 3):
                    acc -= L[m, r] * y[m]
                y[r] = acc / L[r, r]
            trace += y[j]
        out[i] = trace / 3.0


@njit(cache=True, nogil=True)
def _residual_ratios_into(Z, R, U, Q, Xs, Ps, C, apr, rpr):
    """The APR's and the RPR's block ratios of the expected squared residuals (module equations of
    vkfpos_filter.noise.scales) over (B, N, ...) arrays, into apr (B, N, 2) and rpr (B, N - 1, 2)."""
    m4, m6, v6, m3 = np.empty((3, 4, 4)), np.empty((7, 6, 6)), np.empty(6), np.empty((4, 3, 3))
    T_inv, E, M = m4[0], m4[1], m4[2]
    J, T1, T2, Ev, D, CDt, eta = m6[0], m6[1], m6[2], m6[3], m6[4], m6[5], m6[6]
    e = v6
    for b in range(Z.shape[0]):
        for k in range(Z.shape[1]):
            inverse_into(Z[b, k], T_inv)
            compose_into(T_inv, Xs[b, k], E)
            log_into(E, e)  # e = Log(Z^-1 Xs)
            jr_inv_into(e, J, m3)
            matmul6(J, Ps[b, k], T1)
            matmul6_transposed(T1, J, Ev)
            for i in range(6):
                for j in range(6):
                    Ev[i, j] += e[i] * e[j]  # E[v v^T] = e e^T + Jr^-1(e) Ps Jr^-T(e)
            _block_ratios_into(Ev, R[b, k], apr[b, k])
        for k in range(Z.shape[1] - 1):
            inverse_into(Xs[b, k], T_inv)
            compose_into(T_inv, Xs[b, k + 1], M)  # M = Xs_k^-1 Xs_{k+1}
            inverse_into(U[b, k], T_inv)
            compose_into(T_inv, M, E)
            log_into(E, e)  # m = Log(U^-1 M)
            jr_inv_into(e, J, m3)
            adjoint_inv_into(M, D)  # D = Ad(M^-1)
            matmul6_transposed(C[b, k], D, CDt)
            matmul6(D, Ps[b, k], T1)
            matmul6_transposed(T1, D, T2)
            for i in range(6):
                for j in range(6):
                    eta[i, j] = Ps[b, k + 1, i, j] + T2[i, j] - CDt[i, j] - CDt[j, i]
            matmul6(J, eta, T1)
            matmul6_transposed(T1, J, Ev)
            for i in range(6):
                for j in range(6):
                    Ev[i, j] += e[i] * e[j]  # E[w w^T] = m m^T + Jr^-1(m) eta Jr^-T(m)
            _block_ratios_into(Ev, Q[b, k], rpr[b, k])


def log_likelihood(forward, Z, R, threshold):
    """:func:`vkfpos_filter.noise.residuals.log_likelihood`, compiled."""
    arrays = (forward.nis, forward.X_prior, forward.P_prior, Z, R)
    return float(_log_likelihood(*(np.ascontiguousarray(a, dtype=np.float64) for a in arrays), float(threshold)))


@njit(cache=True, nogil=True)
def _log_likelihood(nis, X_prior, P_prior, Z, R, threshold):
    """-1/2 sum_k (min(NIS_k, threshold) + log det S_k) over the frames with a finite NIS, (B, N, ...) arrays."""
    m4, m6, v6, m3 = np.empty((2, 4, 4)), np.empty((4, 6, 6)), np.empty((2, 6)), np.empty((4, 3, 3))
    T_inv, E = m4[0], m4[1]
    H, T1, S, L = m6[0], m6[1], m6[2], m6[3]
    r, inv_diag = v6[0], v6[1]
    total = 0.0
    for b in range(nis.shape[0]):
        for k in range(nis.shape[1]):
            if not np.isfinite(nis[b, k]):
                continue
            inverse_into(X_prior[b, k], T_inv)
            compose_into(T_inv, Z[b, k], E)
            log_into(E, r)  # r = Log((X^-)^-1 Z)
            jl_inv_into(r, H, m3)
            matmul6(H, P_prior[b, k], T1)
            matmul6_transposed(T1, H, S)
            for i in range(6):
                for j in range(6):
                    S[i, j] += R[b, k, i, j]  # S = H P^- H^T + R
            cholesky(S, L, inv_diag)
            log_det = 0.0
            for i in range(6):
                log_det += 2.0 * np.log(L[i, i])
            total += min(nis[b, k], threshold) + log_det
    return -0.5 * total
