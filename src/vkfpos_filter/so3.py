"""The rotation group SO(3) on plain numpy arrays.

Conventions
-----------
- A rotation is a 3x3 matrix; batches have shape ``(..., 3, 3)`` and every
  function broadcasts over the leading axes. Outputs are float64 whatever the
  input dtype.
- A tangent vector (rotation vector) ``theta`` has shape ``(..., 3)``: axis
  times angle, in radians. ``exp(theta)`` is the rotation, ``log(R)`` returns
  the rotation vector of norm in ``[0, pi]``.
- Jacobians follow Sola, Deray, Atchuthan, "A micro Lie theory for state
  estimation in robotics" (arXiv 1812.01537): to first order
  ``Exp(theta + d) = Exp(theta) Exp(Jr(theta) d) = Exp(Jl(theta) d) Exp(theta)``.
- Quaternions always name their order: ``order="wxyz"`` (scalar first) or
  ``order="xyzw"`` (scalar last, as scipy and TUM files). Quaternions returned
  are unit and canonical (``w >= 0``).

The closed forms switch to Taylor series below ``SMALL_ANGLE`` radians and the
logarithm goes through the quaternion (Shepperd's method and ``atan2``), which
stays accurate up to and at ``pi``.
"""

import numpy as np

from ._arrays import as_float_array, map_chunks
from .errors import InputError

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "right_jacobian",
    "left_jacobian",
    "right_jacobian_inv",
    "left_jacobian_inv",
    "from_quaternion",
    "to_quaternion",
    "angle",
    "project",
    "is_valid",
    "ROTATION_TOL",
]

#: Below this angle (rad) the closed forms are replaced by Taylor series.
SMALL_ANGLE = 2e-2
#: Largest entry of |R^T R - I| accepted where a rotation matrix is required.
ROTATION_TOL = 1e-6
#: Largest deviation of a quaternion's norm from 1 that is accepted (then normalized).
QUATERNION_NORM_TOL = 1e-3

_ORDERS = ("wxyz", "xyzw")


# -- small helpers on (..., 3) vectors ---------------------------------------------------


def _cross(a, b):
    """a x b for (..., 3) arrays (faster than np.cross on large batches)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-1)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _norm(theta):
    return np.sqrt(_dot(theta, theta))


def _series(t, direct, taylor):
    """``direct(t)`` with ``taylor(t)`` where t < SMALL_ANGLE (direct never sees those)."""
    small = t < SMALL_ANGLE
    if not np.any(small):
        return direct(t)
    return np.where(small, taylor(t), direct(np.where(small, 1.0, t)))


def _D(t):
    """(1 - (t/2) cot(t/2)) / t^2 = 1/t^2 - (1 + cos t) / (2 t sin t), smooth at pi."""
    return _series(
        t,
        lambda t: (1.0 - 0.5 * t * np.cos(0.5 * t) / np.sin(0.5 * t)) / t**2,
        lambda t: 1.0 / 12.0 + t * t / 720.0 + t**4 / 30240.0,
    )


def _outer(a):
    return a[..., :, None] * a[..., None, :]


def _identity_like(shape):
    return np.broadcast_to(np.eye(3), tuple(shape) + (3, 3))


def _jacobian(theta, sign):
    """I + sign B [theta]x + C [theta]x^2, using [theta]x^2 = theta theta^T - |theta|^2 I."""
    t = _norm(theta)
    _, B, C = _sin_terms(t)
    scale = (1.0 - C * t * t)[..., None, None]
    return (
        scale * _identity_like(t.shape) + sign * B[..., None, None] * _hat(theta) + C[..., None, None] * _outer(theta)
    )


def _jacobian_inv(theta, sign):
    """I + sign 1/2 [theta]x + D [theta]x^2."""
    t = _norm(theta)
    D = _D(t)
    scale = (1.0 - D * t * t)[..., None, None]
    return scale * _identity_like(t.shape) + sign * 0.5 * _hat(theta) + D[..., None, None] * _outer(theta)


def _hat(theta):
    x, y, z = theta[..., 0], theta[..., 1], theta[..., 2]
    W = np.zeros(theta.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2] = -z, y
    W[..., 1, 0], W[..., 1, 2] = z, -x
    W[..., 2, 0], W[..., 2, 1] = -y, x
    return W


def _sin_terms(t):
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


def _components(a):
    """The last axis of ``a`` moved first, contiguous: elementwise maths on it runs ~5x faster."""
    return np.ascontiguousarray(np.moveaxis(a, -1, 0))


def _from_components(buffer):
    """Inverse of the layout trick: (m, n, ...) -> (..., m, n), contiguous."""
    return np.ascontiguousarray(np.moveaxis(buffer, (0, 1), (-2, -1)))


def _rodrigues(x, y, z, A, B, out):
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


def _exp(theta):
    x, y, z = _components(theta)
    A, B, _ = _sin_terms(np.sqrt(x * x + y * y + z * z))
    return _from_components(_rodrigues(x, y, z, A, B, np.empty((3, 3) + theta.shape[:-1])))


def _quaternion_xyzw(R):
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
    q = q / np.sqrt(_dot(q, q))[..., None]
    return np.where(q[..., 3:4] < 0.0, -q, q)


def _rotvec_from_xyzw(q):
    """Rotation vector of unit quaternions (x, y, z, w) with w >= 0 (angle in [0, pi])."""
    v, w = q[..., :3], q[..., 3]
    n = np.sqrt(_dot(v, v))
    small = n < 1e-3
    ws = np.where(small, w, 1.0)
    x2 = (n / ws) ** 2
    scale = np.where(
        small,
        2.0 / ws * (1.0 - x2 / 3.0 + x2 * x2 / 5.0),
        2.0 * np.arctan2(n, w) / np.where(small, 1.0, n),
    )
    return scale[..., None] * v


def _log(R):
    return _rotvec_from_xyzw(_quaternion_xyzw(R))


def _check_order(order):
    if order not in _ORDERS:
        raise InputError(f"quaternion order must be 'wxyz' or 'xyzw', got {order!r}")


def _as_rotation(R, name="R", tol=ROTATION_TOL):
    R = as_float_array(R, name, (3, 3))
    valid = is_valid(R, tol)
    if not np.all(valid):
        bad = tuple(int(i) for i in np.argwhere(~np.atleast_1d(valid))[0]) if R.ndim > 2 else ()
        raise InputError(
            f"`{name}` is not a rotation matrix (|R^T R - I| <= {tol:g} and det(R) = +1 expected)"
            f"{' at index ' + str(bad) if bad else ''}; use so3.project to repair it"
        )
    return R


# -- public API --------------------------------------------------------------------------


def hat(theta):
    """Skew-symmetric matrix [theta]x with [theta]x v = theta x v.

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    return _hat(as_float_array(theta, "theta", (3,)))


def vee(Omega):
    """Inverse of :func:`hat`: the vector of a skew-symmetric matrix.

    Parameters
    ----------
    Omega : array_like of shape (..., 3, 3)
        Skew-symmetric up to 1e-9 (the antisymmetric part is read).

    Returns
    -------
    ndarray of shape (..., 3)
    """
    Omega = as_float_array(Omega, "Omega", (3, 3))
    asymmetry = np.abs(Omega + np.swapaxes(Omega, -1, -2)).max(initial=0.0)
    if asymmetry > 1e-9 * max(1.0, np.abs(Omega).max(initial=0.0)):
        raise InputError(f"`Omega` must be skew-symmetric, |Omega + Omega^T| reaches {asymmetry:.3g}")
    return 0.5 * np.stack(
        (Omega[..., 2, 1] - Omega[..., 1, 2], Omega[..., 0, 2] - Omega[..., 2, 0], Omega[..., 1, 0] - Omega[..., 0, 1]),
        axis=-1,
    )


def exp(theta):
    """Exponential map: rotation vector (rad) to rotation matrix (Rodrigues).

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (77). Any angle is accepted; ``exp(2 pi u)`` is the identity.
    """
    return map_chunks(_exp, as_float_array(theta, "theta", (3,)), (3,), (3, 3))


def log(R):
    """Logarithmic map: rotation matrix to rotation vector of norm in [0, pi].

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)
        Rotation matrices (orthonormal to ``ROTATION_TOL``, det +1).

    Returns
    -------
    ndarray of shape (..., 3)

    Raises
    ------
    InputError
        If ``R`` is not a rotation matrix.

    Notes
    -----
    Computed through the unit quaternion (Shepperd's method) and
    ``2 atan2(|v|, w)``, accurate to machine precision at every angle including
    pi, where either of the two opposite rotation vectors of norm pi is returned.
    """
    return map_chunks(_log, _as_rotation(R), (3, 3), (3,))


def right_jacobian(theta):
    """Right Jacobian Jr(theta): Exp(theta + d) = Exp(theta) Exp(Jr d) to first order.

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (143): Jr = I - (1 - cos t)/t^2 [theta]x + (t - sin t)/t^3 [theta]x^2.
    """
    return _jacobian(as_float_array(theta, "theta", (3,)), -1.0)


def left_jacobian(theta):
    """Left Jacobian Jl(theta) = Jr(-theta): Exp(theta + d) = Exp(Jl d) Exp(theta).

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (145).
    """
    return _jacobian(as_float_array(theta, "theta", (3,)), 1.0)


def right_jacobian_inv(theta):
    """Inverse of the right Jacobian: Log(Exp(theta) Exp(d)) = theta + Jr^-1 d.

    Parameters
    ----------
    theta : array_like of shape (..., 3)
        Rotation vectors with |theta| < 2 pi (the Jacobian is singular at 2 pi).

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (144), with the coefficient written as
    (1 - (t/2) cot(t/2)) / t^2, which is smooth at t = pi.
    """
    return _jacobian_inv(as_float_array(theta, "theta", (3,)), 1.0)


def left_jacobian_inv(theta):
    """Inverse of the left Jacobian (Sola 2018, Eq. (146)).

    Parameters
    ----------
    theta : array_like of shape (..., 3)
        Rotation vectors with |theta| < 2 pi.

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    return _jacobian_inv(as_float_array(theta, "theta", (3,)), -1.0)


def from_quaternion(q, *, order):
    """Rotation matrices from unit quaternions.

    Parameters
    ----------
    q : array_like of shape (..., 4)
        Quaternions in the named order. Their norm must be within
        ``QUATERNION_NORM_TOL`` of 1 (as written in text files); they are
        normalized before use. ``q`` and ``-q`` give the same rotation.
    order : {"wxyz", "xyzw"}
        Position of the scalar part.

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Raises
    ------
    InputError
        On an unknown order, a wrong shape, NaN/inf or a non-unit quaternion.
    """
    _check_order(order)
    q = as_float_array(q, "q", (4,))
    norm = np.sqrt(_dot(q, q))
    off = np.abs(norm - 1.0) > QUATERNION_NORM_TOL
    if np.any(off):
        index = tuple(int(i) for i in np.argwhere(np.atleast_1d(off))[0]) if q.ndim > 1 else ()
        raise InputError(
            f"quaternion `q`{' at index ' + str(index) if index else ''} has norm "
            f"{np.atleast_1d(norm)[np.atleast_1d(off)][0]:.6g}, expected 1 (within {QUATERNION_NORM_TOL:g})"
        )
    q = q / norm[..., None]
    if order == "wxyz":
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    else:
        x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def to_quaternion(R, *, order):
    """Unit quaternions (canonical, w >= 0) of rotation matrices.

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)
    order : {"wxyz", "xyzw"}

    Returns
    -------
    ndarray of shape (..., 4)
        At exactly pi (w = 0) the sign is the one Shepperd's method yields.
    """
    _check_order(order)
    q = _quaternion_xyzw(_as_rotation(R))
    return q if order == "xyzw" else np.concatenate((q[..., 3:], q[..., :3]), axis=-1)


def angle(R):
    """Geodesic angle of rotations, in radians in [0, pi] (|log(R)|).

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (...)
        Equal to ``2 arccos |w|`` of the quaternion, computed with atan2 so that it
        is accurate for small angles too. The rotation error of an estimate is
        ``angle(R_est.T @ R_true)``.
    """
    q = _quaternion_xyzw(_as_rotation(R))
    return 2.0 * np.arctan2(np.sqrt(_dot(q[..., :3], q[..., :3])), q[..., 3])


def project(M):
    """Nearest rotation matrix in the Frobenius norm (SVD), to repair a matrix.

    Parameters
    ----------
    M : array_like of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    M = as_float_array(M, "M", (3, 3))
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0.0, 1.0, d)
    return (U * np.stack((np.ones_like(d), np.ones_like(d), d), axis=-1)[..., None, :]) @ Vt


def is_valid(M, tol=ROTATION_TOL):
    """Whether matrices are rotations: finite, |M^T M - I| <= tol entrywise, det > 0.

    Parameters
    ----------
    M : array_like of shape (..., 3, 3)
    tol : float

    Returns
    -------
    ndarray of bool of shape (...)
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape[-2:] != (3, 3):
        raise InputError(f"expected `M` to have shape (..., 3, 3), got {M.shape}")
    finite = np.all(np.isfinite(M), axis=(-2, -1))
    M = np.where(finite[..., None, None], M, 0.0)
    gram = np.swapaxes(M, -1, -2) @ M - np.eye(3)
    orthonormal = np.abs(gram).max(axis=(-2, -1)) <= tol
    return finite & orthonormal & (np.linalg.det(M) > 0.0)
