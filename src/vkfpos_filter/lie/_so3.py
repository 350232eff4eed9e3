"""The SO(3) core: batched, unchecked maps with the names of "A micro Lie theory".

Sola, Deray, Atchuthan 2018 (arXiv 1812.01537), with ``W = [theta]x`` and
``t = |theta|``::

    exp(theta)    = I + A W + B W^2                    Eq. (77)
    jr(theta)     = I - B W + C W^2                    Eq. (143)
    jl(theta)     = I + B W + C W^2 = jr(-theta)       Eq. (145)
    jr_inv(theta) = I + 1/2 W + D W^2                  Eq. (144)
    jl_inv(theta) = I - 1/2 W + D W^2 = jr_inv(-theta) Eq. (146)

    A = sin t / t,  B = (1 - cos t) / t^2,  C = (t - sin t) / t^3,
    D = (1 - (t/2) cot(t/2)) / t^2 (smooth at pi)

Every function broadcasts over leading axes and trusts its input (finite,
right trailing shape, rotations orthonormal): :mod:`vkfpos_filter.lie.so3` checks
and calls these; internal modules call them directly. The compiled kernels
(:mod:`vkfpos_filter._kernels.lie`) use the same constants.
"""

import numpy as np

#: Below this angle (rad) the closed forms are replaced by Taylor series.
SMALL_ANGLE = 2e-2
#: Below this norm of a quaternion's vector part, Log uses the series of atan.
SMALL_QUATERNION = 1e-3
#: Largest entry of |R^T R - I| accepted where a rotation matrix is required.
ROTATION_TOL = 1e-6


def cross(a, b):
    """a x b for (..., 3) arrays (faster than np.cross on large batches)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-1)


def dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def norm(theta):
    return np.sqrt(dot(theta, theta))


def outer(a):
    return a[..., :, None] * a[..., None, :]


def hat(theta):
    """[theta]x (..., 3, 3) with [theta]x v = theta x v."""
    x, y, z = theta[..., 0], theta[..., 1], theta[..., 2]
    W = np.zeros(theta.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2] = -z, y
    W[..., 1, 0], W[..., 1, 2] = z, -x
    W[..., 2, 0], W[..., 2, 1] = -y, x
    return W


def series(t, direct, taylor):
    """``direct(t)`` with ``taylor(t)`` where t < SMALL_ANGLE (direct never sees those)."""
    small = t < SMALL_ANGLE
    if not np.any(small):
        return direct(t)
    return np.where(small, taylor(t), direct(np.where(small, 1.0, t)))


def sin_terms(t):
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3 with two sines in all."""
    small = t < SMALL_ANGLE
    any_small = np.any(small)
    ts = np.where(small, 1.0, t) if any_small else t
    sin, sin_half = np.sin(ts), np.sin(0.5 * ts)
    A = sin / ts
    B = 2.0 * (sin_half / ts) ** 2
    C = (ts - sin) / (ts * ts * ts)
    if any_small:
        t2 = t * t
        A = np.where(small, 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0)), A)
        B = np.where(small, 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0)), B)
        C = np.where(small, 1.0 / 6.0 - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0)), C)
    return A, B, C


def D(t):
    """(1 - (t/2) cot(t/2)) / t^2 = 1/t^2 - (1 + cos t) / (2 t sin t), smooth at pi."""
    return series(
        t,
        lambda t: (1.0 - 0.5 * t * np.cos(0.5 * t) / np.sin(0.5 * t)) / t**2,
        lambda t: 1.0 / 12.0 + t * t / 720.0 + t**4 / 30240.0,
    )


def _polynomial(theta, a, b, t):
    """I + a W + b W^2 with W^2 = theta theta^T - t^2 I; a is a number or (...), b (...)."""
    identity = np.broadcast_to(np.eye(3), t.shape + (3, 3))
    a = np.asarray(a)[..., None, None] if np.ndim(a) else a
    return (1.0 - b * t * t)[..., None, None] * identity + a * hat(theta) + b[..., None, None] * outer(theta)


def jl(theta):
    """Left Jacobian Jl(theta) = I + B W + C W^2 (Sola Eq. (145))."""
    t = norm(theta)
    _, B, C = sin_terms(t)
    return _polynomial(theta, B, C, t)


def jr(theta):
    """Right Jacobian Jr(theta) = Jl(-theta) = I - B W + C W^2 (Sola Eq. (143))."""
    return jl(-theta)


def jl_inv(theta):
    """Jl(theta)^-1 = I - 1/2 W + D W^2 (Sola Eq. (146)); |theta| < 2 pi."""
    t = norm(theta)
    return _polynomial(theta, -0.5, D(t), t)


def jr_inv(theta):
    """Jr(theta)^-1 = Jl(-theta)^-1 = I + 1/2 W + D W^2 (Sola Eq. (144)); |theta| < 2 pi."""
    return jl_inv(-theta)


def components(a):
    """The last axis of ``a`` moved first, contiguous: elementwise maths on it runs ~5x faster."""
    return np.ascontiguousarray(np.moveaxis(a, -1, 0))


def from_components(buffer):
    """Inverse of the layout trick: (m, n, ...) -> (..., m, n), contiguous."""
    return np.ascontiguousarray(np.moveaxis(buffer, (0, 1), (-2, -1)))


def rodrigues(x, y, z, A, B, out):
    """Write Exp(theta) = cos t I + A [theta]x + B theta theta^T into ``out`` of shape
    (3, 3, ...) or larger, theta = (x, y, z) by components, with cos t = 1 - B t^2."""
    cos = 1.0 - B * (x * x + y * y + z * z)
    Bx, By, Bz = B * x, B * y, B * z
    Ax, Ay, Az = A * x, A * y, A * z
    Bxy, Bxz, Byz = Bx * y, Bx * z, By * z
    out[0, 0] = cos + Bx * x
    out[1, 1] = cos + By * y
    out[2, 2] = cos + Bz * z
    out[0, 1] = Bxy - Az
    out[1, 0] = Bxy + Az
    out[0, 2] = Bxz + Ay
    out[2, 0] = Bxz - Ay
    out[1, 2] = Byz - Ax
    out[2, 1] = Byz + Ax
    return out


def exp(theta):
    """Exp(theta) = I + A W + B W^2: (..., 3) -> (..., 3, 3)."""
    x, y, z = components(theta)
    A, B, _ = sin_terms(np.sqrt(x * x + y * y + z * z))
    return from_components(rodrigues(x, y, z, A, B, np.empty((3, 3) + theta.shape[:-1])))


def quaternion_xyzw(R):
    """Unit quaternion (x, y, z, w) with w >= 0 of rotation matrices, by Shepperd's method."""
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = r00 + r11 + r22
    s01, d01 = R[..., 1, 0] + R[..., 0, 1], R[..., 1, 0] - R[..., 0, 1]
    s02, d02 = R[..., 2, 0] + R[..., 0, 2], R[..., 0, 2] - R[..., 2, 0]
    s12, d12 = R[..., 2, 1] + R[..., 1, 2], R[..., 2, 1] - R[..., 1, 2]
    candidates = np.stack(
        (
            np.stack((1.0 + 2.0 * r00 - trace, s01, s02, d12), axis=-1),
            np.stack((s01, 1.0 + 2.0 * r11 - trace, s12, d02), axis=-1),
            np.stack((s02, s12, 1.0 + 2.0 * r22 - trace, d01), axis=-1),
            np.stack((d12, d02, d01, 1.0 + trace), axis=-1),
        ),
        axis=-2,
    )
    choice = np.argmax(np.stack((r00, r11, r22, trace), axis=-1), axis=-1)
    q = np.take_along_axis(candidates, choice[..., None, None], axis=-2)[..., 0, :]
    q = q / np.sqrt(dot(q, q))[..., None]
    return np.where(q[..., 3:4] < 0.0, -q, q)


def rotvec_from_xyzw(q):
    """Rotation vector 2 atan2(|v|, w) v / |v| of unit quaternions (x, y, z, w), w >= 0 (angle in [0, pi])."""
    v, w = q[..., :3], q[..., 3]
    n = np.sqrt(dot(v, v))
    small = n < SMALL_QUATERNION
    ws = np.where(small, w, 1.0)
    x2 = (n / ws) ** 2
    scale = np.where(
        small,
        2.0 / ws * (1.0 - x2 / 3.0 + x2 * x2 / 5.0),
        2.0 * np.arctan2(n, w) / np.where(small, 1.0, n),
    )
    return scale[..., None] * v


def log(R):
    """Log(R) through the quaternion: (..., 3, 3) -> (..., 3), |theta| in [0, pi]."""
    return rotvec_from_xyzw(quaternion_xyzw(R))


def is_rotation(M, tol=ROTATION_TOL):
    """Whether (..., 3, 3) matrices are finite, orthonormal to ``tol`` entrywise and of det > 0: bool (...)."""
    finite = np.all(np.isfinite(M), axis=(-2, -1))
    M = np.where(finite[..., None, None], M, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: not a rotation, without a warning
        gram = np.swapaxes(M, -1, -2) @ M - np.eye(3)
        orthonormal = np.abs(gram).max(axis=(-2, -1)) <= tol
        return finite & orthonormal & (np.linalg.det(M) > 0.0)
