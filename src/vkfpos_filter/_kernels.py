"""Compiled (numba) kernels for the sequential loops of the filter and the smoother.

The filter and the RTS recursions are sequential in time, so numpy cannot
vectorize them over frames, and on 4x4 / 6x6 arrays numpy's per-call overhead
dominates (hundreds of microseconds a step). These kernels run the same
equations as :mod:`vkfpos_filter.ekf` and :mod:`vkfpos_filter.smoother`, one
frame at a time, compiled by numba; the tests check them against the numpy
implementation to 1e-10. The EKF step works in place on preallocated scratch
arrays (the ``*_into`` functions write into arrays they are given), takes its
views without reference counts (:func:`_unmanaged`) and runs blocks of a batch
on all cores; ``benchmarks/RESULTS.md`` tells what each of these bought.
"""

import numba
import numpy as np
from numba import njit, prange, types
from numba.extending import intrinsic

SMALL = 2e-2  # the Taylor switch of vkfpos_filter.so3


@intrinsic
def _data_pointer(typingctx, array):
    """The data pointer of an array, typed (a plain pointer: no reference to the array's owner)."""
    signature = types.CPointer(array.dtype)(array)

    def codegen(context, builder, signature, args):
        return context.make_array(signature.args[0])(context, builder, args[0]).data

    return signature, codegen


@njit(cache=True)
def _unmanaged(a):
    """A view of the C-contiguous array ``a`` that numba does not reference-count; ``a`` must outlive it.

    Every view numba takes of an array (``X[b, k]``) and every array a compiled function receives
    costs an atomic increment and decrement of the owner's reference count, on a cache line that all
    threads share: in the EKF step they took about half the time. Views of an unmanaged array cost
    none.
    """
    if not a.flags.c_contiguous:
        raise ValueError("an unmanaged view needs a C-contiguous array")
    return numba.carray(_data_pointer(a), a.shape)


@njit(cache=True)
def _mm(A, B):
    """A @ B for small matrices, without a BLAS call."""
    C = np.empty((A.shape[0], B.shape[1]))
    _matmul(A, B, C)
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
def _dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True)
def _matmul(A, B, out):
    """out = A @ B for small matrices (out must not alias A or B)."""
    n, m = A.shape
    p = B.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _copy_into(src, dst):
    """dst[...] = src for small 2-D arrays of one shape (a loop: numba's slice assignment checks for
    overlap and costs more than the copy)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True)
def _copy_vector_into(src, dst):
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _matmul6(A, B, out):
    """out = A @ B for 6x6 matrices (fixed sizes let the compiler unroll: 3x faster than _matmul)."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _matmul3(A, B, out):
    """out = A @ B for 3x3 matrices."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _compose_into(A, B, out):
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
def _matmul6_block(A, B, out):
    """out = A @ B for 6x6 matrices with A = [[A11, A12], [0, A22]] in 3x3 blocks (Ad, SE(3) Jacobians)."""
    for i in range(6):
        k0 = 3 if i >= 3 else 0  # A[i, k] = 0 for i >= 3 > k
        for j in range(6):
            acc = 0.0
            for k in range(k0, 6):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _matmul6_by_block(A, B, out):
    """out = A @ B for 6x6 matrices with B = [[B11, B12], [0, B22]] in 3x3 blocks."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(3 if j < 3 else 6):  # B[k, j] = 0 for k >= 3 > j
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def _matmul6_by_blockdiag(A, D, out):
    """out = A @ D for 6x6 matrices with D = blockdiag(D11, D22) in 3x3 blocks (a tangent covariance of
    per-axis pose-vector variances, see _tangent_covariance_into)."""
    for i in range(6):
        for j in range(6):
            k = 3 if j >= 3 else 0
            out[i, j] = A[i, k] * D[k, j] + A[i, k + 1] * D[k + 1, j] + A[i, k + 2] * D[k + 2, j]


@njit(cache=True)
def _symmetric_product_block(A, B, out):
    """out = A @ B^T for 6x6 matrices whose product is symmetric (A = B M with M symmetric), with
    B = [[B11, B12], [0, B22]] in 3x3 blocks: the upper triangle is computed and mirrored."""
    for i in range(6):
        for j in range(i, 6):
            acc = 0.0
            for k in range(3 if j >= 3 else 0, 6):
                acc += A[i, k] * B[j, k]
            out[i, j] = out[j, i] = acc


@njit(cache=True)
def _sandwich_block(A, M, out, tmp):
    """out = A M A^T (exactly symmetric) for 6x6 matrices, M symmetric, A = [[A11, A12], [0, A22]];
    tmp is 6x6 scratch."""
    _matmul6_block(A, M, tmp)
    _symmetric_product_block(tmp, A, out)


@njit(cache=True)
def _joseph_into(IKH, IKHP, K, KR, out):
    """out = (I - K H) P (I - K H)^T + K R K^T (exactly symmetric) from IKH = I - K H, IKHP = (I - K H) P
    and KR = K R."""
    for i in range(6):
        for j in range(i, 6):
            acc = 0.0
            for k in range(6):
                acc += IKHP[i, k] * IKH[j, k] + KR[i, k] * K[j, k]
            out[i, j] = out[j, i] = acc


@njit(cache=True)
def _cholesky(S, L, inv_diag):
    """Lower-triangular L with L L^T = S (6x6, symmetric positive definite) and 1 / diag(L)."""
    for i in range(6):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = np.sqrt(acc)
                inv_diag[i] = 1.0 / L[i, i]
            else:
                L[i, j] = acc * inv_diag[j]
        for j in range(i + 1, 6):
            L[i, j] = 0.0


@njit(cache=True)
def _cholesky_solve_into(L, inv_diag, B):
    """B <- (L L^T)^-1 B in place, L (6, 6), B (6, m); the columns are solved together (innermost loop)."""
    m = B.shape[1]
    for i in range(6):  # L Y = B
        for k in range(i):
            a = L[i, k]
            for c in range(m):
                B[i, c] -= a * B[k, c]
        for c in range(m):
            B[i, c] *= inv_diag[i]
    for i in range(5, -1, -1):  # L^T X = Y
        for k in range(i + 1, 6):
            a = L[k, i]
            for c in range(m):
                B[i, c] -= a * B[k, c]
        for c in range(m):
            B[i, c] *= inv_diag[i]


@njit(cache=True)
def _series(t):
    """A = sin t/t, B = (1-cos t)/t^2, C = (t-sin t)/t^3, D = (1-(t/2)cot(t/2))/t^2 and the two
    coefficients of the SE(3) coupling block, E = (t^2+2cos t-2)/(2t^4), G = (2t-3sin t+t cos t)/(2t^5).

    Two trigonometric calls, on t/2: sin t = 2 s c, cos t = 1 - 2 s^2.
    """
    t2 = t * t
    if t < SMALL:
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
    if n < 1e-3:
        x2 = (n / w) ** 2
        scale = 2.0 / w * (1.0 - x2 / 3.0 + x2 * x2 / 5.0)
    else:
        scale = 2.0 * np.arctan2(n, w) / n
    theta[0], theta[1], theta[2] = scale * x, scale * y, scale * z


@njit(cache=True)
def _Q_into(rho, theta, C, E, G, out, r0, c0):
    """out[r0:r0+3, c0:c0+3] = the coupling block of the SE(3) left Jacobian (Sola 2018, Eq. (180)),

        Q = 1/2 P + C (W P + P W + W P W) + E (W^2 P + P W^2 - 3 W P W) + G (W P W^2 + W^2 P W),

    P = [rho]x, W = [theta]x, with C, E, G of _series, written out with the skew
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
def _exp_into(tau, T):
    """T = Exp(tau), tau = (rho, theta)."""
    theta = tau[3:]
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    A, B, C, _, _, _ = _series(t)
    _so3_poly_into(theta, A, B, T, 0, 0)  # R = I + A [theta]x + B [theta]x^2
    for i in range(3):
        T[i, 3] = 0.0
        T[3, i] = 0.0
    T[3, 3] = 1.0
    _cross_terms(theta, tau[:3], B, C, T[:3, 3], 0)  # t = Jl(theta) rho


@njit(cache=True)
def _log_into(T, tau):
    """tau = Log(T) = (Jl^-1(theta) t, theta)."""
    theta = tau[3:]
    _so3_log_into(T, theta)
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, _, D, _, _ = _series(t)
    _cross_terms(theta, T[:3, 3], -0.5, D, tau, 0)


@njit(cache=True)
def _inverse_into(T, out):
    """out = T^-1 = [R^T, -R^T t]."""
    for i in range(3):
        for j in range(3):
            out[i, j] = T[j, i]
        out[i, 3] = -(T[0, i] * T[0, 3] + T[1, i] * T[1, 3] + T[2, i] * T[2, 3])
        out[3, i] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _jacobian_into(tau, sign, J, w3):
    """J = Jl(tau) (sign +1) or Jr(tau) = Jl(-tau) (sign -1) of SE(3): [[Jl, Q], [0, Jl]] at sign tau."""
    rho, theta = w3[0, 0], w3[0, 1]
    for i in range(3):
        rho[i], theta[i] = sign * tau[i], sign * tau[3 + i]
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, B, C, _, E, G = _series(t)
    _so3_poly_into(theta, B, C, J, 0, 0)
    _so3_poly_into(theta, B, C, J, 3, 3)
    for i in range(3):
        for j in range(3):
            J[3 + i, j] = 0.0
    _Q_into(rho, theta, C, E, G, J, 0, 3)


@njit(cache=True)
def _jacobian_inv_into(tau, sign, J, w3):
    """J = Jl^-1(tau) (sign +1) or Jr^-1(tau) (sign -1) of SE(3): [[Jl^-1, -Jl^-1 Q Jl^-1], [0, Jl^-1]]."""
    rho, theta = w3[0, 0], w3[0, 1]
    for i in range(3):
        rho[i], theta[i] = sign * tau[i], sign * tau[3 + i]
    t = np.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    _, _, C, D, E, G = _series(t)
    _so3_poly_into(theta, -0.5, D, J, 0, 0)
    _so3_poly_into(theta, -0.5, D, J, 3, 3)
    Qm, Ji, QJi = w3[1], w3[2], w3[3]
    _Q_into(rho, theta, C, E, G, Qm, 0, 0)
    _copy_into(J[:3, :3], Ji)
    _matmul3(Qm, Ji, QJi)
    for i in range(3):
        for j in range(3):
            J[i, 3 + j] = -(Ji[i, 0] * QJi[0, j] + Ji[i, 1] * QJi[1, j] + Ji[i, 2] * QJi[2, j])
            J[3 + i, j] = 0.0


@njit(cache=True)
def se3_exp(tau):
    T = np.empty((4, 4))
    _exp_into(np.ascontiguousarray(tau), T)
    return T


@njit(cache=True)
def se3_log(T):
    tau = np.empty(6)
    _log_into(np.ascontiguousarray(T), tau)
    return tau


@njit(cache=True)
def se3_inverse(T):
    out = np.empty((4, 4))
    _inverse_into(T, out)
    return out


@njit(cache=True)
def se3_jacobian(tau, sign):
    """Jl (sign +1) or Jr (sign -1) of SE(3)."""
    J = np.empty((6, 6))
    _jacobian_into(tau, sign, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def se3_jacobian_inv(tau, sign):
    """Jl^-1 (sign +1) or Jr^-1 (sign -1) of SE(3)."""
    J = np.empty((6, 6))
    _jacobian_inv_into(tau, sign, J, np.empty((4, 3, 3)))
    return J


@njit(cache=True)
def _pose_vector_into(p, T, Jr):
    """T = T(p) = [Exp_SO3(phi), t] and Jr = Jr_SO3(phi) for the pose vector p = (t, phi)."""
    phi = p[3:]
    t = np.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
    A, B, C, _, _, _ = _series(t)
    _so3_poly_into(phi, A, B, T, 0, 0)
    _so3_poly_into(phi, -B, C, Jr, 0, 0)
    for i in range(3):
        T[i, 3] = p[i]
        T[3, i] = 0.0
    T[3, 3] = 1.0


@njit(cache=True)
def _tangent_covariance_into(T, Jr, var, C):
    """C = G diag(var) G^T with G = blockdiag(R^T, Jr(phi)) (see vkfpos_filter.gaussian.tangent_covariance)."""
    for i in range(3):
        for j in range(3):
            ct, cr = 0.0, 0.0
            for k in range(3):
                ct += T[k, i] * var[k] * T[k, j]
                cr += Jr[i, k] * var[3 + k] * Jr[j, k]
            C[i, j], C[3 + i, 3 + j] = ct, cr
            C[i, 3 + j] = C[3 + i, j] = 0.0


@njit(cache=True)
def _adjoint_inv_into(T, Ad):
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
def _measurement_into(pose, variances, Z, R, Jr, var):
    """Z = T(p) and R = G diag(var) G^T of one pose vector and its block (2,) or per-axis (6,)
    variances; Jr (3, 3) and var (6,) are scratch."""
    _axis_variances_into(variances, var)
    _pose_vector_into(pose, Z, Jr)
    _tangent_covariance_into(Z, Jr, var, R)


@njit(cache=True)
def pose_inputs(pose, variances):
    """Poses T(p) (M, L, 4, 4) and tangent covariances G diag(var) G^T (M, L, 6, 6) of pose vectors
    (M, L, 6) with block or per-axis variances (M, L, 2 | 6) (vkfpos_filter.gaussian.tangent_covariance)."""
    N, B = pose.shape[0], pose.shape[1]
    T, C = np.empty((N, B, 4, 4)), np.empty((N, B, 6, 6))
    Jr, var = np.empty((3, 3)), np.empty(6)
    for k in range(N):
        for b in range(B):
            _measurement_into(pose[k, b], variances[k, b], T[k, b], C[k, b], Jr, var)
    return T, C


@njit(cache=True)
def adjoint_inverse(U):
    """Ad(U^-1) (M, L, 6, 6) of poses (M, L, 4, 4)."""
    N, B = U.shape[0], U.shape[1]
    F = np.empty((N, B, 6, 6))
    for k in range(N):
        for b in range(B):
            _adjoint_inv_into(U[k, b], F[k, b])
    return F


@njit(cache=True)
def _gain_into(P, Rm, H, HP, S, L, d, KT, K):
    """S = H P H^T + R, its Cholesky factor L (1 / diag in d) and the gain K = P H^T S^-1 (K^T = S^-1 H P).

    H is block upper triangular, as every SE(3) Jacobian and their products are.
    """
    _matmul6_block(H, P, HP)
    _symmetric_product_block(HP, H, S)
    for i in range(6):
        for j in range(6):
            S[i, j] += Rm[i, j]
    _cholesky(S, L, d)
    _copy_into(HP, KT)
    _cholesky_solve_into(L, d, KT)
    for i in range(6):
        for j in range(6):
            K[i, j] = KT[j, i]


@njit(cache=True)
def _predict_into(x_prev, p_prev, U, Q, F, x, p, m6):
    """X^- = X U, P^- = F P F^T + Q, from x_prev, p_prev into x, p; m6 is (2, 6, 6) scratch."""
    _compose_into(x_prev, U, x)
    _sandwich_block(F, p_prev, m6[0], m6[1])
    for i in range(6):
        for j in range(6):
            p[i, j] = m6[0, i, j] + Q[i, j]


@njit(cache=True)
def _update_into(x, p, Z, Rm, threshold, iterations, m6, v6, m4, m3):
    """One correction (see vkfpos_filter.ekf) of x, p in place; returns accepted, nis.

    Scratch: m6 (10, 6, 6), v6 (5, 6), m4 (2, 4, 4), m3 (4, 3, 3), passed as
    plain arrays (a tuple of arrays costs a reference count per member and call).
    """
    H, HP, S, L, KT, K, IKH, A, B, J = m6[0], m6[1], m6[2], m6[3], m6[4], m6[5], m6[6], m6[7], m6[8], m6[9]
    r, delta, e, y, d = v6[0], v6[1], v6[2], v6[3], v6[4]
    T, E = m4[0], m4[1]
    _inverse_into(x, T)
    _compose_into(T, Z, E)
    _log_into(E, r)  # r = Log((X^-)^-1 Z)
    _jacobian_inv_into(r, 1.0, H, m3)  # H = Jl^-1(r)
    _gain_into(p, Rm, H, HP, S, L, d, KT, K)
    _copy_vector_into(r, y)
    _cholesky_solve_into(L, d, y.reshape(6, 1))
    nis = _dot(r, y)  # r^T S^-1 r
    if nis > threshold:
        return False, nis
    for i in range(6):
        delta[i] = _dot(K[i], r)  # delta = K r
    if iterations > 1:
        _inverse_into(Z, T)
        _compose_into(T, x, E)  # Z^-1 X^-, the same in every iteration
    for _ in range(iterations - 1):
        _exp_into(delta, A[:4, :4])
        _compose_into(E, A[:4, :4], T)
        _log_into(T, e)  # e_i = Log(Z^-1 X^- Exp(delta_i))
        _jacobian_inv_into(e, -1.0, A, m3)
        _jacobian_into(delta, -1.0, B, m3)
        _matmul6(A, B, H)  # H_i = Jr^-1(e_i) Jr(delta_i)
        _gain_into(p, Rm, H, HP, S, L, d, KT, K)
        for i in range(6):
            y[i] = _dot(H[i], delta) - e[i]  # H_i delta_i - e_i
        converged = True
        for i in range(6):
            step = _dot(K[i], y)  # delta_{i+1} = K_i (H_i delta_i - e_i)
            converged = converged and abs(step - delta[i]) < 1e-12
            e[i] = step
        _copy_vector_into(e, delta)
        if converged:
            break
    # Joseph form, then the reset to the chart of X^- Exp(delta): P = Jr(delta) P^+ Jr(delta)^T
    _matmul6_by_block(K, H, IKH)
    for i in range(6):
        for j in range(6):
            IKH[i, j] = (1.0 if i == j else 0.0) - IKH[i, j]
    _matmul6(IKH, p, A)  # (I - K H) P^-
    _matmul6_by_blockdiag(K, Rm, B)  # K R
    _joseph_into(IKH, A, K, B, S)
    _jacobian_into(delta, -1.0, J, m3)
    _sandwich_block(J, S, p, A)
    _exp_into(delta, E)
    _compose_into(x, E, T)  # X = X^- Exp(delta)
    _copy_into(T, x)
    return True, nis


@njit(cache=True, parallel=True)
def ekf_forward(
    apr_pose, apr_var, valid, rpr_pose, rpr_var, threshold, reinit_after, iterations, keep_priors, blocks
):  # fmt: skip
    """The EKF over pose vectors (B, N, 6) and their block or per-axis variances (B, N, 2 | 6) (N - 1 for
    the RPR), and valid (B, N).

    reinit_after < 0 means never. Returns X, P, nis, accepted, X_prior, P_prior (batch-major: (B, N, ...))
    and start as vkfpos_filter.sequence._forward. Each step converts its own APR and RPR into the tangent
    space (Z, R, U, Q, F), so nothing of size (N, B, 6, 6) goes through memory but the results; the batch
    is cut into ``blocks`` that run on all cores, time outside, batch inside (memory order); each step
    works in place on scratch arrays (at 6x6, allocating temporaries costs more than the arithmetic) and
    takes its views of unmanaged arrays (see _unmanaged).
    """
    B, N = valid.shape
    out_X, out_P = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    prior_shape = (B, N) if keep_priors else (1, 1)
    out_X_prior, out_P_prior = np.empty(prior_shape + (4, 4)), np.empty(prior_shape + (6, 6))
    nis, accepted = np.full((B, N), np.nan), np.zeros((B, N), np.bool_)
    start, rejections = np.zeros(B, np.int64), np.zeros(B, np.int64)
    for b in range(B):
        while not valid[b, start[b]]:
            start[b] += 1
    blocks = max(1, min(B, blocks))
    scratch6, scratch4, scratch3 = (
        np.empty((blocks, 13, 6, 6)),
        np.empty((blocks, 3, 4, 4)),
        np.empty((blocks, 4, 3, 3)),
    )
    scratch_vectors = np.empty((blocks, 6, 6))
    # unmanaged views (see _unmanaged) of the arrays the loop takes views of, all of which outlive it:
    # arguments, results, and scratch the loop itself indexes
    apr_pose, apr_var, rpr_pose, rpr_var = (
        _unmanaged(apr_pose),
        _unmanaged(apr_var),
        _unmanaged(rpr_pose),
        _unmanaged(rpr_var),
    )
    X, P, X_prior, P_prior = _unmanaged(out_X), _unmanaged(out_P), _unmanaged(out_X_prior), _unmanaged(out_P_prior)
    for block in prange(blocks):
        m6, m4, m3 = _unmanaged(scratch6[block]), _unmanaged(scratch4[block]), _unmanaged(scratch3[block])
        v6 = _unmanaged(scratch_vectors[block])
        Z, R, U, Q, F = m4[2], m6[10], m4[1], m6[11], m6[12]
        var = v6[5]
        for k in range(N):
            for b in range(block * B // blocks, (block + 1) * B // blocks):
                k0 = start[b]
                x, p = X[b, k], P[b, k]
                if k <= k0:  # frames up to the first APR wait at it
                    _measurement_into(apr_pose[b, k0], apr_var[b, k0], x, p, m3[0], var)
                    accepted[b, k] = k == k0
                else:
                    _measurement_into(rpr_pose[b, k - 1], rpr_var[b, k - 1], U, Q, m3[0], var)
                    _adjoint_inv_into(U, F)
                    _predict_into(X[b, k - 1], P[b, k - 1], U, Q, F, x, p, m6)
                if keep_priors:
                    _copy_into(x, X_prior[b, k])
                    _copy_into(p, P_prior[b, k])
                if k > k0 and valid[b, k]:
                    _measurement_into(apr_pose[b, k], apr_var[b, k], Z, R, m3[0], var)
                    ok, value = _update_into(x, p, Z, R, threshold, iterations, m6, v6, m4, m3)
                    nis[b, k], accepted[b, k] = value, ok
                    rejections[b] = 0 if ok else rejections[b] + 1
                    if reinit_after > 0 and rejections[b] >= reinit_after:
                        _copy_into(Z, x)
                        _copy_into(R, p)
                        rejections[b] = 0
    return out_X, out_P, nis, accepted, out_X_prior, out_P_prior, start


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
