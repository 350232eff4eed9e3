"""SE(3) in compiled form: the maps of :mod:`vkfpos_filter.lie._se3` one element at a time, written into
arrays they are given (``*_into``), and the conversion of the networks' pose vectors and variances into
poses and tangent covariances (:func:`vkfpos_filter.lie.gaussian.tangent_covariance`). The allocating
wrappers (:func:`exp`, :func:`log`, :func:`jr`...) are what the parity tests compare with numpy."""

import numpy as np
from numba import njit

from ..lie._so3 import SMALL_ANGLE, SMALL_QUATERNION
from .linalg import matmul3


@njit(cache=True)
def series(t):
    """A = sin t/t, B = (1-cos t)/t^2, C = (t-sin t)/t^3, D = (1-(t/2)cot(t/2))/t^2 and the two
    coefficients of the SE(3) coupling block, E = (t^2+2cos t-2)/(2t^4), G = (2t-3sin t+t cos t)/(2t^5).

    Two trigonometric calls, on t/2: sin t = 2 s c, cos t = 1 - 2 s^2.
    """
    t2 = t * t
    if t < SMALL_ANGLE:
        A = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0))
        B = 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0))
        C = 1.0 / 6.0 - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0))
        D = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
        E = 1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0
        G = 1.0 / 120.0 - t2 / 2520.0 + t2 * t2 / 120960.0
    else:
        h = 0.5 * t
        s, c = np.sin(h), np.cos(h)
        sin_t, cos_t = 2.0 * s * c, 1.0 - 2.0 * s * s
        inv_t = 1.0 / t
        inv_t2 = inv_t * inv_t
        A = sin_t * inv_t
        B = 2.0 * s * s * inv_t2
        C = (t - sin_t) * inv_t2 * inv_t
        D = (1.0 - h * c / s) * inv_t2
        E = 0.5 * (t2 + 2.0 * cos_t - 2.0) * inv_t2 * inv_t2
        G = 0.5 * (2.0 * t - 3.0 * sin_t + t * cos_t) * inv_t2 * inv_t2 * inv_t
    return A, B, C, D, E, G


@njit(cache=True)
def _so3_poly_into(theta, a, b, M, r0, c0):
    """M[r0:r0+3, c0:c0+3] = I + a [theta]x + b [theta]x^2, with [theta]x^2 = theta theta^T - |theta|^2 I."""
    t2 = theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2
    for i in range(3):
        for j in range(3):
            M[r0 + i, c0 + j] = b * theta[i] * theta[j]
        M[r0 + i, c0 + i] += 1.0 - b * t2
    M[r0 + 0, c0 + 1] -= a * theta[2]
    M[r0 + 0, c0 + 2] += a * theta[1]
    M[r0 + 1, c0 + 0] += a * theta[2]
    M[r0 + 1, c0 + 2] -= a * theta[0]
    M[r0 + 2, c0 + 0] -= a * theta[1]
    M[r0 + 2, c0 + 1] += a * theta[0]


@njit(cache=True)
def _cross_terms(theta, v, a, b, out, o):
    """out[o:o+3] = v + a theta x v + b theta x (theta x v)."""
    c0 = theta[1] * v[2] - theta[2] * v[1]
    c1 = theta[2] * v[0] - theta[0] * v[2]
    c2 = theta[0] * v[1] - theta[1] * v[0]
    d0 = theta[1] * c2 - theta[2] * c1
    d1 = theta[2] * c0 - theta[0] * c2
    d2 = theta[0] * c1 - theta[1] * c0
    out[o + 0] = v[0] + a * c0 + b * d0
    out[o + 1] = v[1] + a * c1 + b * d1
    out[o + 2] = v[2] + a * c2 + b * d2


@njit(cache=True)
def _so3_log_into(R, theta):
    """Rotation vector through the quaternion (Shepperd's method), |theta| in [0, pi]."""
    r00, r11, r22 = R[0, 0], R[1, 1], R[2, 2]
    trace = r00 + r11 + r22
    if trace >= r00 and trace >= r11 and trace >= r22:
        x, y, z, w = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 1.0 + trace
    elif r00 >= r11 and r00 >= r22:
        x, y, z, w = 1.0 + 2.0 * r00 - trace, R[1, 0] + R[0, 1], R[2, 0] + R[0, 2], R[2, 1] - R[1, 2]
    elif r11 >= r22:
        x, y, z, w = R[1, 0] + R[0, 1], 1.0 + 2.0 * r11 - trace, R[2, 1] + R[1, 2], R[0, 2] - R[2, 0]
    else:
        x, y, z, w = R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], 1.0 + 2.0 * r22 - trace, R[1, 0] - R[0, 1]
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        norm = -norm
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    n = np.sqrt(x * x + y * y + z * z)
    if n < SMALL_QUATERNION:
        x2 = (n / w) ** 2
        scale = 2.0 / w * (1.0 - x2 / 3.0 + x2 * x2 / 5.0)
    else:
        scale = 2.0 * np.arctan2(n, w) / n
    theta[0], theta[1], theta[2] = scale * x, scale * y, scale * z


@njit(cache=True)
def _Q_into(rho, theta, C, E, G, out, r0, c0):
    """out[r0:r0+3, c0:c0+3] = the coupling block of the SE(3) left Jacobian (Sola 2018, Eq. (180)),

        Q = 1/2 P + C (W P + P W + W P W) + E (W^2 P + P W^2 - 3 W P W) + G (W P W^2 + W^2 P W),

    P = [rho]x, W = [theta]x, with C, E, G of series, written out with the skew
    identities W P = rho theta^T - d I, W P W = -d W, W^2 = theta theta^T - t^2 I
    (d = theta . rho, c = theta x rho, t = |theta|):

        Q = C (rho theta^T + theta rho^T - 2 d I) + E (theta c^T - c theta^T) - 2 G d (theta theta^T - t^2 I)
            + [(1/2 - 2 E t^2) rho + (3 E - C) d theta]x
    """
    d = theta[0] * rho[0] + theta[1] * rho[1] + theta[2] * rho[2]
    t2 = theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2
    c0_ = theta[1] * rho[2] - theta[2] * rho[1]
    c1_ = theta[2] * rho[0] - theta[0] * rho[2]
    c2_ = theta[0] * rho[1] - theta[1] * rho[0]
    for i in range(3):
        ci = c0_ if i == 0 else (c1_ if i == 1 else c2_)
        for j in range(3):
            cj = c0_ if j == 0 else (c1_ if j == 1 else c2_)
            out[r0 + i, c0 + j] = (
                C * (rho[i] * theta[j] + theta[i] * rho[j])
                + E * (theta[i] * cj - ci * theta[j])
                - 2.0 * G * d * theta[i] * theta[j]
            )
        out[r0 + i, c0 + i] += 2.0 * d * (G * t2 - C)
    a, b = 0.5 - 2.0 * E * t2, (3.0 * E - C) * d
    s0, s1, s2 = a * rho[0] + b * theta[0], a * rho[1] + b * theta[1], a * rho[2] + b * theta[2]
    out[r0 + 0, c0 + 1] -= s2
    out[r0 + 0, c0 + 2] += s1
    out[r0 + 1, c0 + 0] += s2
    out[r0 + 1, c0 + 2] -= s0
    out[r0 + 2, c0 + 0] -= s1
    out[r0 + 2, c0 + 1] += s0


@njit(cache=True)
def exp_into(tau, T):
    """T = Exp(tau), tau = (rho, theta)."""
    theta = tau[3:]
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    A, B, C, _, _, _ = series(t)
    _so3_poly_into(theta, A, B, T, 0, 0)  # R = I + A [theta]x + B [theta]x^2
    for i in range(3):
        T[i, 3] = 0.0
        T[3, i] = 0.0
    T[3, 3] = 1.0
    _cross_terms(theta, tau[:3], B, C, T[:3, 3], 0)  # t = Jl(theta) rho


@njit(cache=True)
def log_into(T, tau):
    """tau = Log(T) = (Jl^-1(theta) t, theta)."""
    theta = tau[3:]
    _so3_log_into(T, theta)
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, _, D, _, _ = series(t)
    _cross_terms(theta, T[:3, 3], -0.5, D, tau, 0)


@njit(cache=True)
def inverse_into(T, out):
    """out = T^-1 = [R^T, -R^T t]."""
    for i in range(3):
        for j in range(3):
            out[i, j] = T[j, i]
        out[i, 3] = -(T[0, i] * T[0, 3] + T[1, i] * T[1, 3] + T[2, i] * T[2, 3])
        out[3, i] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def compose_into(A, B, out):
    """out = A @ B for SE(3) matrices: [Ra Rb, Ra tb + ta]."""
    for i in range(3):
        for j in range(4):
            acc = A[i, 3] if j == 3 else 0.0
            for k in range(3):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc
        out[3, i] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _jl_of_into(rho, theta, J, w3):
    """J = Jl(rho, theta) of SE(3) = [[Jl, Q], [0, Jl]]; w3 (4, 3, 3) is scratch."""
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, B, C, _, E, G = series(t)
    _so3_poly_into(theta, B, C, J, 0, 0)
    _so3_poly_into(theta, B, C, J, 3, 3)
    for i in range(3):
        for j in range(3):
            J[3 + i, j] = 0.0
    _Q_into(rho, theta, C, E, G, J, 0, 3)


@njit(cache=True)
def _jl_inv_of_into(rho, theta, J, w3):
    """J = Jl(rho, theta)^-1 of SE(3) = [[Jl^-1, -Jl^-1 Q Jl^-1], [0, Jl^-1]]; w3 (4, 3, 3) is scratch."""
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, C, D, E, G = series(t)
    _so3_poly_into(theta, -0.5, D, J, 0, 0)
    _so3_poly_into(theta, -0.5, D, J, 3, 3)
    Qm, Ji, QJi = w3[1], w3[2], w3[3]
    _Q_into(rho, theta, C, E, G, Qm, 0, 0)
    _so3_poly_into(theta, -0.5, D, Ji, 0, 0)  # Jl^-1 again, into plain 3x3 scratch
    matmul3(Qm, Ji, QJi)
    for i in range(3):
        for j in range(3):
            J[i, 3 + j] = -(Ji[i, 0] * QJi[0, j] + Ji[i, 1] * QJi[1, j] + Ji[i, 2] * QJi[2, j])
            J[3 + i, j] = 0.0


@njit(cache=True)
def _split_into(tau, negate, w3):
    """(rho, theta) of tau, or of -tau, as views of w3[0]."""
    rho, theta = w3[0, 0], w3[0, 1]
    for i in range(3):
        rho[i], theta[i] = (-tau[i], -tau[3 + i]) if negate else (tau[i], tau[3 + i])
    return rho, theta


@njit(cache=True)
def jl_into(tau, J, w3):
    """J = Jl(tau); w3 (4, 3, 3) is scratch."""
    rho, theta = _split_into(tau, False, w3)
    _jl_of_into(rho, theta, J, w3)


@njit(cache=True)
def jr_into(tau, J, w3):
    """J = Jr(tau) = Jl(-tau); w3 (4, 3, 3) is scratch."""
    rho, theta = _split_into(tau, True, w3)
    _jl_of_into(rho, theta, J, w3)


@njit(cache=True)
def jl_inv_into(tau, J, w3):
    """J = Jl(tau)^-1; w3 (4, 3, 3) is scratch."""
    rho, theta = _split_into(tau, False, w3)
    _jl_inv_of_into(rho, theta, J, w3)


@njit(cache=True)
def jr_inv_into(tau, J, w3):
    """J = Jr(tau)^-1 = Jl(-tau)^-1; w3 (4, 3, 3) is scratch."""
    rho, theta = _split_into(tau, True, w3)
    _jl_inv_of_into(rho, theta, J, w3)


@njit(cache=True)
def exp(tau):
    T = np.empty((4, 4))
    exp_into(np.ascontiguousarray(tau), T)
    return T


@njit(cache=True)
def log(T):
    tau = np.empty(6)
    log_into(np.ascontiguousarray(T), tau)
    return tau


@njit(cache=True)
def inverse(T):
    out = np.empty((4, 4))
    inverse_into(T, out)
    return out


@njit(cache=True)
def jl(tau):
    J = np.empty((6, 6))
    jl_into(tau, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def jr(tau):
    J = np.empty((6, 6))
    jr_into(tau, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def jl_inv(tau):
    J = np.empty((6, 6))
    jl_inv_into(tau, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def jr_inv(tau):
    J = np.empty((6, 6))
    jr_inv_into(tau, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def _pose_vector_into(p, T, Jr):
    """T = T(p) = [Exp_SO3(phi), t] and Jr = Jr_SO3(phi) for the pose vector p = (t, phi)."""
    phi = p[3:]
    t = np.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
    A, B, C, _, _, _ = series(t)
    _so3_poly_into(phi, A, B, T, 0, 0)
    _so3_poly_into(phi, -B, C, Jr, 0, 0)
    for i in range(3):
        T[i, 3] = p[i]
        T[3, i] = 0.0
    T[3, 3] = 1.0


@njit(cache=True)
def _tangent_covariance_into(T, Jr, var, C):
    """C = G diag(var) G^T with G = blockdiag(R^T, Jr(phi)) (see vkfpos_filter.lie.gaussian.tangent_covariance)."""
    for i in range(3):
        for j in range(3):
            ct, cr = 0.0, 0.0
            for k in range(3):
                ct += T[k, i] * var[k] * T[k, j]
                cr += Jr[i, k] * var[3 + k] * Jr[j, k]
            C[i, j], C[3 + i, 3 + j] = ct, cr
            C[i, 3 + j] = C[3 + i, j] = 0.0


@njit(cache=True)
def adjoint_inv_into(T, Ad):
    """Ad = Ad(T^-1) = [[R^T, [-R^T t]x R^T], [0, R^T]]."""
    s0 = -(T[0, 0] * T[0, 3] + T[1, 0] * T[1, 3] + T[2, 0] * T[2, 3])  # s = -R^T t
    s1 = -(T[0, 1] * T[0, 3] + T[1, 1] * T[1, 3] + T[2, 1] * T[2, 3])
    s2 = -(T[0, 2] * T[0, 3] + T[1, 2] * T[1, 3] + T[2, 2] * T[2, 3])
    for i in range(3):
        for j in range(3):
            Ad[i, j] = Ad[3 + i, 3 + j] = T[j, i]
            Ad[3 + i, j] = 0.0
    for j in range(3):
        c0, c1, c2 = T[j, 0], T[j, 1], T[j, 2]  # column j of R^T
        Ad[0, 3 + j] = s1 * c2 - s2 * c1
        Ad[1, 3 + j] = s2 * c0 - s0 * c2
        Ad[2, 3 + j] = s0 * c1 - s1 * c0


@njit(cache=True)
def _axis_variances_into(variances, var):
    """var = per-axis variances (6,) of block (2,) or per-axis (6,) ones."""
    if variances.shape[0] == 2:
        for a in range(3):
            var[a], var[3 + a] = variances[0], variances[1]
    else:
        for a in range(6):
            var[a] = variances[a]


@njit(cache=True)
def measurement_into(pose, variances, Z, R, Jr, var):
    """Z = T(p) and R = G diag(var) G^T of one pose vector and its block (2,) or per-axis (6,)
    variances; Jr (3, 3) and var (6,) are scratch."""
    _axis_variances_into(variances, var)
    _pose_vector_into(pose, Z, Jr)
    _tangent_covariance_into(Z, Jr, var, R)


@njit(cache=True)
def pose_inputs(pose, variances):
    """Poses T(p) (M, L, 4, 4) and tangent covariances G diag(var) G^T (M, L, 6, 6) of pose vectors
    (M, L, 6) with block or per-axis variances (M, L, 2 | 6) (vkfpos_filter.lie.gaussian.tangent_covariance)."""
    N, B = pose.shape[0], pose.shape[1]
    T, C = np.empty((N, B, 4, 4)), np.empty((N, B, 6, 6))
    Jr, var = np.empty((3, 3)), np.empty(6)
    for k in range(N):
        for b in range(B):
            measurement_into(pose[k, b], variances[k, b], T[k, b], C[k, b], Jr, var)
    return T, C


@njit(cache=True)
def adjoint_inverse(U):
    """Ad(U^-1) (M, L, 6, 6) of poses (M, L, 4, 4)."""
    N, B = U.shape[0], U.shape[1]
    F = np.empty((N, B, 6, 6))
    for k in range(N):
        for b in range(B):
            adjoint_inv_into(U[k, b], F[k, b])
    return F
