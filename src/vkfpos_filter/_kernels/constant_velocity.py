"""The constant-velocity EKF compiled: the mirror of :func:`vkfpos_filter.filtering.constant_velocity.cv_forward`.

Same equations, one a line, per sequence of the batch; ``tests/filtering/test_constant_velocity.py`` checks it
against the numpy reference to 1e-9.
"""

import numpy as np
from numba import njit

from ..filtering.forward import CVPass, initial_covariance
from .lie import adjoint_inv_into, exp, inverse, jl_inv, jr, log
from .linalg import mm, mv

_LOG_2PI = float(np.log(2.0 * np.pi))


@njit(cache=True)
def _blockdiag(A, B):
    out = np.zeros((12, 12))
    out[:6, :6] = A
    out[6:, 6:] = B
    return out


@njit(cache=True)
def _symmetric(P):
    return 0.5 * (P + P.T)


@njit(cache=True)
def _white_acceleration(q_t, q_r, dt):
    """Qc: [[q dt^3/3, q dt^2/2], [q dt^2/2, q dt]] per axis (q_t on rho, q_r on theta)."""
    Qc = np.zeros((12, 12))
    for i in range(6):
        q = q_t if i < 3 else q_r
        Qc[i, i] = q * dt**3 / 3.0
        Qc[i, i + 6] = Qc[i + 6, i] = q * dt**2 / 2.0
        Qc[i + 6, i + 6] = q * dt
    return Qc


@njit(cache=True)
def cv_forward_kernel(Z, R, valid, dt, q, threshold, reinit_after, initial):
    """Arguments as :func:`~vkfpos_filter.filtering.constant_velocity.cv_forward` (q (B, 2), reinit_after 0 for
    never, ``initial`` the vague start (12, 12)); returns the arrays of its CVPass in order."""
    B, N = valid.shape
    X, v, P = np.empty((B, N, 4, 4)), np.zeros((B, N, 6)), np.empty((B, N, 12, 12))
    X_prior, v_prior, P_prior = np.empty((B, N, 4, 4)), np.zeros((B, N, 6)), np.empty((B, N, 12, 12))
    F_all, Q_all = np.zeros((B, N, 12, 12)), np.zeros((B, N, 12, 12))
    nis, accepted, loglik = np.full((B, N), np.nan), np.zeros((B, N), np.bool_), np.zeros(B)
    eye6, eye12 = np.eye(6), np.eye(12)
    for b in range(B):
        first = 0
        while not valid[b, first]:
            first += 1
        x, vel, cov = Z[b, first].copy(), np.zeros(6), initial.copy()
        rejected = 0
        for k in range(N):
            F_all[b, k] = eye12
            if k > 0:
                h = dt[b, k - 1]
                xi = vel * h  # xi = v dt
                U = exp(xi)
                J = jr(xi)
                F = eye12.copy()
                Ad = np.empty((6, 6))
                adjoint_inv_into(U, Ad)
                F[:6, :6] = Ad  # Ad(U^-1)
                F[:6, 6:] = J * h  # Jr(xi) dt
                M = _blockdiag(J, eye6)
                Q = mm(mm(M, _white_acceleration(q[b, 0], q[b, 1], h)), M.T)  # Q = M Qc M^T
                x = mm(x, U)  # X^- = X U
                cov = _symmetric(mm(mm(F, cov), F.T) + Q)  # P^- = F P F^T + Q
                F_all[b, k], Q_all[b, k] = F, Q
            X_prior[b, k], v_prior[b, k], P_prior[b, k] = x, vel, cov
            if valid[b, k]:
                r = log(mm(inverse(x), Z[b, k]))  # r = Log((X^-)^-1 Z)
                H = np.zeros((6, 12))
                H[:, :6] = jl_inv(r)  # H = [Jl^-1(r), 0]
                S = _symmetric(mm(mm(H, cov), H.T) + R[b, k])  # S = H P^- H^T + R
                K = np.linalg.solve(S, mm(H, cov)).T  # K = P^- H^T S^-1
                nis_k = np.dot(r, np.linalg.solve(S, r))  # r^T S^-1 r
                logdet = np.linalg.slogdet(S)[1]
                loglik[b] += -0.5 * (logdet + min(nis_k, threshold) + 6 * _LOG_2PI)  # rejected: at the gate
                nis[b, k] = nis_k
                if nis_k <= threshold:
                    delta = mv(K, r)  # delta = K r
                    I_KH = eye12 - mm(K, H)
                    posterior = mm(mm(I_KH, cov), I_KH.T) + mm(mm(K, R[b, k]), K.T)  # Joseph form
                    reset = _blockdiag(jr(delta[:6]), eye6)
                    cov = _symmetric(mm(mm(reset, posterior), reset.T))  # to the corrected pose's chart
                    x = mm(x, exp(delta[:6]))  # X = X^- Exp(delta_x)
                    vel = vel + delta[6:]  # v = v^- + delta_v
                    accepted[b, k] = True
                    rejected = 0
                else:
                    rejected += 1
                    if reinit_after > 0 and rejected >= reinit_after:
                        x = Z[b, k].copy()
                        cov = initial.copy()
                        cov[:6, :6] = R[b, k]
                        vel = np.zeros(6)
                        rejected = 0
            X[b, k], v[b, k], P[b, k] = x, vel, cov
    return X, v, P, nis, accepted, loglik, X_prior, v_prior, P_prior, F_all, Q_all


def cv_forward(Z, R, valid, dt, acceleration, *, threshold=np.inf, reinit_after=None):
    """:func:`vkfpos_filter.filtering.constant_velocity.cv_forward` (same arguments and CVPass), compiled."""
    B = valid.shape[0]
    q = np.ascontiguousarray(np.broadcast_to(np.asarray(acceleration, float), (B, 2)))
    arrays = cv_forward_kernel(
        np.ascontiguousarray(Z, float), np.ascontiguousarray(R, float), np.ascontiguousarray(valid, bool),
        np.ascontiguousarray(dt, float), q, float(threshold), int(reinit_after or 0), initial_covariance(1)[0],
    )  # fmt: skip
    return CVPass(*arrays)
