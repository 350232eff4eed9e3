"""Compiled (numba) kernels for the sequential loops of the filter and the smoother.

The filter and the RTS recursions are sequential in time, so numpy cannot
vectorize them over frames, and on 4x4 / 6x6 arrays numpy's per-call overhead
dominates (hundreds of microseconds a step). These kernels run the same
equations as :mod:`vkfpos_filter.ekf` and :mod:`vkfpos_filter.smoother`, one
frame and one sequence at a time, compiled by numba; the tests check them
against the numpy implementation to 1e-10.
"""

import numpy as np
from numba import njit

SMALL = 2e-2  # the Taylor switch of vkfpos_filter.so3


@njit(cache=True)
def _mm(A, B):
    """A @ B for small matrices, without a BLAS call."""
    n, m = A.shape
    p = B.shape[1]
    C = np.zeros((n, p))
    for i in range(n):
        for k in range(m):
            a = A[i, k]
            for j in range(p):
                C[i, j] += a * B[k, j]
    return C


@njit(cache=True)
def _mv(A, x):
    """A @ x for a small matrix and vector."""
    n, m = A.shape
    y = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += A[i, k] * x[k]
        y[i] = acc
    return y


@njit(cache=True)
def _cholesky_solve(S, B):
    """S^-1 B for a symmetric positive definite S (n, n) and B (n, m), by Cholesky."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = np.sqrt(acc) if i == j else acc / L[j, j]
    X = B.copy()
    m = B.shape[1]
    for c in range(m):
        for i in range(n):  # L y = b
            acc = X[i, c]
            for k in range(i):
                acc -= L[i, k] * X[k, c]
            X[i, c] = acc / L[i, i]
        for i in range(n - 1, -1, -1):  # L^T x = y
            acc = X[i, c]
            for k in range(i + 1, n):
                acc -= L[k, i] * X[k, c]
            X[i, c] = acc / L[i, i]
    return X


@njit(cache=True)
def _series(t):
    """A = sin t/t, B = (1-cos t)/t^2, C = (t-sin t)/t^3, D = (1-(t/2)cot(t/2))/t^2."""
    t2 = t * t
    if t < SMALL:
        A = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0))
        B = 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0))
        C = 1.0 / 6.0 - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0))
        D = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        s, h = np.sin(t), 0.5 * t
        A = s / t
        B = 2.0 * (np.sin(h) / t) ** 2
        C = (t - s) / (t2 * t)
        D = (1.0 - h * np.cos(h) / np.sin(h)) / t2
    return A, B, C, D


@njit(cache=True)
def _hat(v):
    W = np.zeros((3, 3))
    W[0, 1], W[0, 2] = -v[2], v[1]
    W[1, 0], W[1, 2] = v[2], -v[0]
    W[2, 0], W[2, 1] = -v[1], v[0]
    return W


@njit(cache=True)
def _so3_jacobian(theta, sign):
    """Jl (sign +1) or Jr (sign -1): I + sign B [theta]x + C [theta]x^2."""
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, B, C, _ = _series(t)
    W = _hat(theta)
    return np.eye(3) + sign * B * W + C * _mm(W, W)


@njit(cache=True)
def _so3_jacobian_inv(theta, sign):
    """Jl^-1 (sign -1) or Jr^-1 (sign +1): I + sign 1/2 [theta]x + D [theta]x^2."""
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, _, D = _series(t)
    W = _hat(theta)
    return np.eye(3) + sign * 0.5 * W + D * _mm(W, W)


@njit(cache=True)
def _so3_log(R):
    """Rotation vector through the quaternion (Shepperd's method), |theta| in [0, pi]."""
    r00, r11, r22 = R[0, 0], R[1, 1], R[2, 2]
    trace = r00 + r11 + r22
    q = np.empty(4)  # x, y, z, w
    if trace >= r00 and trace >= r11 and trace >= r22:
        q[0], q[1], q[2], q[3] = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 1.0 + trace
    elif r00 >= r11 and r00 >= r22:
        q[0], q[1], q[2], q[3] = 1.0 + 2.0 * r00 - trace, R[1, 0] + R[0, 1], R[2, 0] + R[0, 2], R[2, 1] - R[1, 2]
    elif r11 >= r22:
        q[0], q[1], q[2], q[3] = R[1, 0] + R[0, 1], 1.0 + 2.0 * r11 - trace, R[2, 1] + R[1, 2], R[0, 2] - R[2, 0]
    else:
        q[0], q[1], q[2], q[3] = R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], 1.0 + 2.0 * r22 - trace, R[1, 0] - R[0, 1]
    q /= np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    if q[3] < 0.0:
        q = -q
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    w = q[3]
    if n < 1e-3:
        x2 = (n / w) ** 2
        scale = 2.0 / w * (1.0 - x2 / 3.0 + x2 * x2 / 5.0)
    else:
        scale = 2.0 * np.arctan2(n, w) / n
    return scale * q[:3]


@njit(cache=True)
def _Q(rho, theta):
    """Coupling block of the SE(3) left Jacobian (Sola 2018, Eq. (180))."""
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, C, _ = _series(t)
    t2 = t * t
    if t < SMALL:
        c2 = 1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0
        c3 = 1.0 / 120.0 - t2 / 2520.0 + t2 * t2 / 120960.0
    else:
        c2 = (t2 + 2.0 * np.cos(t) - 2.0) / (2.0 * t2 * t2)
        c3 = (2.0 * t - 3.0 * np.sin(t) + t * np.cos(t)) / (2.0 * t2 * t2 * t)
    P, W = _hat(rho), _hat(theta)
    WP, PW = _mm(W, P), _mm(P, W)
    WPW = _mm(WP, W)
    W2 = _mm(W, W)
    return 0.5 * P + C * (WP + PW + WPW) + c2 * (_mm(W2, P) + _mm(P, W2) - 3.0 * WPW) + c3 * (_mm(WPW, W) + _mm(W2, PW))


@njit(cache=True)
def se3_exp(tau):
    rho, theta = tau[:3].copy(), tau[3:].copy()
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    A, B, _, _ = _series(t)
    W = _hat(theta)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + A * W + B * _mm(W, W)
    T[:3, 3] = _mv(_so3_jacobian(theta, 1.0), rho)
    return T


@njit(cache=True)
def se3_log(T):
    theta = _so3_log(T[:3, :3])
    tau = np.empty(6)
    tau[:3] = _mv(_so3_jacobian_inv(theta, -1.0), T[:3, 3].copy())
    tau[3:] = theta
    return tau


@njit(cache=True)
def se3_inverse(T):
    Ti = np.eye(4)
    Rt = T[:3, :3].T.copy()
    Ti[:3, :3] = Rt
    Ti[:3, 3] = -_mv(Rt, T[:3, 3].copy())
    return Ti


@njit(cache=True)
def se3_jacobian(tau, sign):
    """Jl (sign +1) or Jr (sign -1) of SE(3)."""
    rho, theta = sign * tau[:3], sign * tau[3:]
    J = np.zeros((6, 6))
    Jl = _so3_jacobian(theta, 1.0)
    J[:3, :3] = Jl
    J[3:, 3:] = Jl
    J[:3, 3:] = _Q(rho, theta)
    return J


@njit(cache=True)
def se3_jacobian_inv(tau, sign):
    """Jl^-1 (sign +1) or Jr^-1 (sign -1) of SE(3)."""
    rho, theta = sign * tau[:3], sign * tau[3:]
    J = np.zeros((6, 6))
    Jl_inv = _so3_jacobian_inv(theta, -1.0)
    J[:3, :3] = Jl_inv
    J[3:, 3:] = Jl_inv
    J[:3, 3:] = -_mm(_mm(Jl_inv, _Q(rho, theta)), Jl_inv)
    return J


@njit(cache=True)
def _gain(P, H, R):
    HP = _mm(H, P)
    S = _mm(HP, H.T) + R  # S = H P H^T + R
    K = _cholesky_solve(S, HP).T  # K = P H^T S^-1
    return S, K


@njit(cache=True)
def ekf_update(X, P, Z, R, threshold, iterations):
    """One correction (see vkfpos_filter.ekf); returns X, P, accepted, nis."""
    r = se3_log(_mm(se3_inverse(X), Z))  # r = Log((X^-)^-1 Z)
    H = se3_jacobian_inv(r, 1.0)  # H = Jl^-1(r)
    S, K = _gain(P, H, R)
    nis = np.sum(r * _cholesky_solve(S, r.reshape(6, 1))[:, 0])  # r^T S^-1 r
    if nis > threshold:
        return X, P, False, nis
    delta = _mv(K, r)  # delta = K r
    Z_inv = se3_inverse(Z)
    for _ in range(iterations - 1):
        e = se3_log(_mm(_mm(Z_inv, X), se3_exp(delta)))  # e_i = Log(Z^-1 X^- Exp(delta_i))
        H = _mm(se3_jacobian_inv(e, -1.0), se3_jacobian(delta, -1.0))  # H_i = Jr^-1(e_i) Jr(delta_i)
        S, K = _gain(P, H, R)
        delta_next = _mv(K, _mv(H, delta) - e)  # delta_{i+1} = K_i (H_i delta_i - e_i)
        converged = np.max(np.abs(delta_next - delta)) < 1e-12
        delta = delta_next
        if converged:
            break
    I_KH = np.eye(6) - _mm(K, H)
    P_post = _mm(_mm(I_KH, P), I_KH.T) + _mm(_mm(K, R), K.T)  # Joseph form
    J = se3_jacobian(delta, -1.0)  # Jr(delta)
    P_post = _mm(_mm(J, P_post), J.T)  # reset to the chart of X^- Exp(delta)
    return _mm(X, se3_exp(delta)), 0.5 * (P_post + P_post.T), True, nis


@njit(cache=True)
def ekf_forward(Z, R, valid, U, Q, F, threshold, reinit_after, iterations, keep_priors):
    """The EKF over time-major arrays (N, B, ...); reinit_after < 0 means never.

    Returns X, P, nis, accepted, X_prior, P_prior, start as sequence._forward.
    """
    N, B = valid.shape
    X = np.empty((N, B, 4, 4))
    P = np.empty((N, B, 6, 6))
    X_prior = np.empty((N, B, 4, 4)) if keep_priors else np.empty((1, 1, 4, 4))
    P_prior = np.empty((N, B, 6, 6)) if keep_priors else np.empty((1, 1, 6, 6))
    nis = np.full((N, B), np.nan)
    accepted = np.zeros((N, B), np.bool_)
    start = np.zeros(B, np.int64)
    for b in range(B):
        k0 = 0
        while not valid[k0, b]:
            k0 += 1
        start[b] = k0
        x, p = Z[k0, b].copy(), R[k0, b].copy()
        rejections = 0
        for k in range(N):
            if k > k0:
                x = _mm(x, U[k - 1, b])  # X^- = X U
                p = _mm(_mm(F[k - 1, b], p), F[k - 1, b].T) + Q[k - 1, b]  # P^- = F P F^T + Q
                p = 0.5 * (p + p.T)
                if keep_priors:
                    X_prior[k, b], P_prior[k, b] = x, p
                if valid[k, b]:
                    x, p, ok, value = ekf_update(x, p, Z[k, b], R[k, b], threshold, iterations)
                    nis[k, b], accepted[k, b] = value, ok
                    rejections = 0 if ok else rejections + 1
                    if reinit_after > 0 and rejections >= reinit_after:
                        x, p, rejections = Z[k, b].copy(), R[k, b].copy(), 0
            elif keep_priors:
                X_prior[k, b], P_prior[k, b] = x, p
            accepted[k0, b] = True
            X[k, b], P[k, b] = x, p
    return X, P, nis, accepted, X_prior, P_prior, start


@njit(cache=True)
def rts_backward(X, P, X_prior_inv, P_prior, G):
    """The RTS mean and covariance recursions over (N, B, ...) (see vkfpos_filter.smoother)."""
    N, B = X.shape[0], X.shape[1]
    Xs, Ps = X.copy(), P.copy()
    for b in range(B):
        for k in range(N - 2, -1, -1):
            Delta = se3_log(_mm(X_prior_inv[k, b], Xs[k + 1, b]))  # Log((X^-_{k+1})^-1 Xs_{k+1})
            d = _mv(G[k, b], Delta)  # d_k = G_k Delta
            Xs[k, b] = _mm(X[k, b], se3_exp(d))  # Xs_k = X_k Exp(d_k)
            Jr_d = se3_jacobian(d, -1.0)
            A = _mm(_mm(Jr_d, G[k, b]), se3_jacobian_inv(Delta, -1.0))  # Jr(d) G Jr^-1(Delta)
            GPG = _mm(_mm(G[k, b], P_prior[k + 1, b]), G[k, b].T)
            Bk = _mm(_mm(Jr_d, P[k, b] - GPG), Jr_d.T)
            Ps_k = _mm(_mm(A, Ps[k + 1, b]), A.T) + Bk
            Ps[k, b] = 0.5 * (Ps_k + Ps_k.T)
    return Xs, Ps
