"""The SE(3) core: batched, unchecked maps with the names of "A micro Lie theory".

Tangent ``tau = (rho, theta)``; Sola, Deray, Atchuthan 2018 (arXiv 1812.01537)::

    exp(tau)    = [[Exp(theta), Jl(theta) rho], [0, 1]]          Eq. (172)
    log(T)      = (Jl(theta)^-1 t, Log(R))                        Eq. (173)
    adjoint(T)  = [[R, [t]x R], [0, R]]                           Eq. (174)
    jl(tau)     = [[Jl(theta), Q(rho, theta)], [0, Jl(theta)]]    Eqs. (179)-(180)
    jr(tau)     = jl(-tau)
    jl_inv(tau) = [[Jl^-1, -Jl^-1 Q Jl^-1], [0, Jl^-1]]
    jr_inv(tau) = jl_inv(-tau)

As in :mod:`vkfpos_filter.lie._so3`, nothing is checked here: :mod:`vkfpos_filter.lie.se3`
validates and calls these, internal modules call them directly.
"""

import numpy as np

from . import _so3


def assemble(R, t):
    """[[R, t], [0, 1]] of rotations (..., 3, 3) and translations (..., 3)."""
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def exp(tau):
    """Exp(tau): (..., 6) -> (..., 4, 4)."""
    u, v, w, x, y, z = _so3.components(tau)
    t2 = x * x + y * y + z * z
    A, B, C = _so3.sin_terms(np.sqrt(t2))
    T = np.zeros((4, 4) + tau.shape[:-1])
    _so3.rodrigues(x, y, z, A, B, T)
    # translation Jl(theta) rho = (1 - C t^2) rho + B theta x rho + C theta (theta . rho)
    a, c = 1.0 - C * t2, C * (x * u + y * v + z * w)
    T[0, 3] = a * u + B * (y * w - z * v) + c * x
    T[1, 3] = a * v + B * (z * u - x * w) + c * y
    T[2, 3] = a * w + B * (x * v - y * u) + c * z
    T[3, 3] = 1.0
    return _so3.from_components(T)


def log(T):
    """Log(T): (..., 4, 4) -> (..., 6), |theta| in [0, pi]."""
    theta = _so3.log(T[..., :3, :3])
    t = T[..., :3, 3]
    angle = _so3.norm(theta)
    D = _so3.D(angle)
    # rho = Jl(theta)^-1 t = t - 1/2 theta x t + D (theta (theta . t) - |theta|^2 t)
    rho = (
        t
        - 0.5 * _so3.cross(theta, t)
        + D[..., None] * (_so3.dot(theta, t)[..., None] * theta - (angle * angle)[..., None] * t)
    )
    return np.concatenate((rho, theta), axis=-1)


def inverse(T):
    """T^-1 = [[R^T, -R^T t], [0, 1]]."""
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return assemble(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def adjoint(T):
    """Ad(T) = [[R, [t]x R], [0, R]] (..., 6, 6)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(T.shape[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., :3, 3:] = _so3.hat(t) @ R
    Ad[..., 3:, 3:] = R
    return Ad


def Q(rho, theta):
    """The coupling block of the left Jacobian (Sola Eq. (180)), P = [rho]x, W = [theta]x::

    Q = 1/2 P + C (W P + P W + W P W) + E (W^2 P + P W^2 - 3 W P W) + G (W P W^2 + W^2 P W)

    with C = (t - sin t)/t^3, E = (t^2 + 2 cos t - 2)/(2 t^4), G = (2t - 3 sin t + t cos t)/(2 t^5).
    """
    t = _so3.norm(theta)
    _, _, C = _so3.sin_terms(t)
    E = _so3.series(
        t,
        lambda t: (t * t + 2.0 * np.cos(t) - 2.0) / (2.0 * t**4),
        lambda t: 1.0 / 24.0 - t * t / 720.0 + t**4 / 40320.0,
    )
    G = _so3.series(
        t,
        lambda t: (2.0 * t - 3.0 * np.sin(t) + t * np.cos(t)) / (2.0 * t**5),
        lambda t: 1.0 / 120.0 - t * t / 2520.0 + t**4 / 120960.0,
    )
    P, W = _so3.hat(rho), _so3.hat(theta)
    WP, PW = W @ P, P @ W
    WPW = WP @ W
    W2 = W @ W
    return (
        0.5 * P
        + C[..., None, None] * (WP + PW + WPW)
        + E[..., None, None] * (W2 @ P + P @ W2 - 3.0 * WPW)
        + G[..., None, None] * (WPW @ W + W2 @ PW)
    )


def jl(tau):
    """Left Jacobian (..., 6, 6): Exp(tau + d) = Exp(Jl d) Exp(tau) to first order."""
    rho, theta = tau[..., :3], tau[..., 3:]
    J = np.zeros(tau.shape[:-1] + (6, 6))
    Jl = _so3.jl(theta)
    J[..., :3, :3] = Jl
    J[..., 3:, 3:] = Jl
    J[..., :3, 3:] = Q(rho, theta)
    return J


def jr(tau):
    """Right Jacobian (..., 6, 6): Exp(tau + d) = Exp(tau) Exp(Jr d) to first order."""
    return jl(-tau)


def jl_inv(tau):
    """Jl(tau)^-1 (..., 6, 6); |theta| < 2 pi."""
    rho, theta = tau[..., :3], tau[..., 3:]
    J = np.zeros(tau.shape[:-1] + (6, 6))
    Jl_inv = _so3.jl_inv(theta)
    J[..., :3, :3] = Jl_inv
    J[..., 3:, 3:] = Jl_inv
    J[..., :3, 3:] = -Jl_inv @ Q(rho, theta) @ Jl_inv
    return J


def jr_inv(tau):
    """Jr(tau)^-1 = Jl(-tau)^-1 (..., 6, 6); |theta| < 2 pi."""
    return jl_inv(-tau)


def from_pose_vector(p):
    """T(p) = [[Exp(phi), t], [0, 1]] of the networks' pose vectors p = (t, phi) (..., 6)."""
    return assemble(_so3.exp(p[..., 3:]), p[..., :3])


def pose_vector_jacobian(p):
    """G = blockdiag(R^T, Jr_SO3(phi)) (..., 6, 6): T(p)^-1 T(p + n) = Exp(G n) to first order."""
    G = np.zeros(p.shape[:-1] + (6, 6))
    G[..., :3, :3] = np.swapaxes(_so3.exp(p[..., 3:]), -1, -2)
    G[..., 3:, 3:] = _so3.jr(p[..., 3:])
    return G


def is_pose(T, tol=_so3.ROTATION_TOL):
    """Whether (..., 4, 4) matrices are finite rigid transforms [[R, t], [0, 0, 0, 1]]: bool (...)."""
    finite = np.all(np.isfinite(T), axis=(-2, -1))
    bottom = np.all(np.where(finite[..., None], T[..., 3, :], 0.0) == np.array([0.0, 0.0, 0.0, 1.0]), axis=-1)
    return _so3.is_rotation(T[..., :3, :3], tol) & bottom & finite
