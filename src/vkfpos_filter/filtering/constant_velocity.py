"""An APR alone: a constant-velocity motion prior on SE(3) in place of the RPR.

The state is the pose ``X = T_wc`` and the body velocity ``v = (rho', theta')`` (m/s, rad/s: the
right tangent per second), with the error ``X_true = X Exp(dx)``, ``v_true = v + dv`` and the
covariance ``P`` (12 x 12) of ``(dx, dv)``.

Motion over ``dt`` (white-noise acceleration, spectral density ``q`` per block: ``q_t`` (m^2/s^3)
on rho, ``q_r`` (rad^2/s^3) on theta)::

    X' = X Exp(v dt + a),   v' = v + b,   (a, b) ~ N(0, Qc)
    Qc = [[q dt^3/3, q dt^2/2], [q dt^2/2, q dt]]          # per axis

With ``U = Exp(v dt)`` and ``xi = v dt``,
``X Exp(dx) Exp(xi + dv dt + a) = X U Exp(Ad(U^-1) dx + Jr(xi) (dv dt + a))`` to first order, so::

    X^- = X U,   v^- = v
    F   = [[Ad(U^-1), Jr(xi) dt], [0, I]]
    Q   = M Qc M^T,   M = blockdiag(Jr(xi), I)
    P^- = F P F^T + Q

The correction is the APR's, as in :mod:`vkfpos_filter.filtering.ekf` (``r = Log((X^-)^-1 Z)``,
``H = [Jl^-1(r), 0]``, Joseph form, the reset ``blockdiag(Jr(delta_x), I)``), with the same gate
and re-initialization. The smoother is the SE(3) RTS of :mod:`vkfpos_filter.filtering.smoother` on the
12-dimensional state (the velocity block is Euclidean: its transports are the identity).

The filter starts at frame 0 from the first APR pose with a vague prior
(:data:`vkfpos_filter.filtering.forward.INITIAL_STD`), so frames before the first measurement carry wide
covariances in the filter and are recovered by the smoother. With ``noise="adaptive"`` the densities
``q`` and factors on the APR covariances are learned by :mod:`vkfpos_filter.noise.motion`; the causal
filter refits them on the frames seen so far, at the same frames as the RPR filter
(:mod:`vkfpos_filter.fusion.adaptive`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..lie import _se3
from ..lie._arrays import symmetric, transpose
from .forward import CVPass, after_update, initial_covariance

if TYPE_CHECKING:
    from .._typing import ArrayLike, FloatArray

__all__ = [
    "cv_forward",
    "cv_predict",
    "cv_update",
    "cv_smooth",
    "cv_step",
    "cv_window_smoothed",
    "DEFAULT_ACCELERATION",
]

#: Default acceleration spectral densities (q_t m^2/s^3, q_r rad^2/s^3): handheld motion.
DEFAULT_ACCELERATION = (1.0, 1.0)
_LOG_2PI = float(np.log(2.0 * np.pi))


def _blockdiag(A, B):
    out = np.zeros(A.shape[:-2] + (12, 12))
    out[..., :6, :6], out[..., 6:, 6:] = A, B
    return out


def _white_acceleration(q, dt):
    """Qc (B, 12, 12) of densities q (B, 2) over dt (B,): [[q dt^3/3, q dt^2/2], [q dt^2/2, q dt]] per axis."""
    per_axis = np.repeat(q, 3, axis=-1)  # (B, 6)
    d = dt[:, None]
    Qc = np.zeros(dt.shape + (12, 12))
    i = np.arange(6)
    Qc[:, i, i] = per_axis * d**3 / 3.0
    Qc[:, i, i + 6] = Qc[:, i + 6, i] = per_axis * d**2 / 2.0
    Qc[:, i + 6, i + 6] = per_axis * d
    return Qc


def cv_forward(
    Z: FloatArray, R: FloatArray, valid: np.ndarray, dt: FloatArray, acceleration: ArrayLike, *,
    threshold: float = np.inf, reinit_after: int | None = None,
) -> CVPass:  # fmt: skip
    """The constant-velocity EKF over a batch of sequences.

    Parameters
    ----------
    Z : ndarray of shape (B, N, 4, 4)
        APR poses (any value where ``valid`` is False).
    R : ndarray of shape (B, N, 6, 6)
        Their covariances in the right tangent at Z.
    valid : ndarray of bool, shape (B, N)
    dt : ndarray of shape (B, N - 1)
        Seconds between frames (> 0).
    acceleration : array_like of shape (2,) or (B, 2)
        (q_t, q_r), see the module notes.
    threshold : float
        Chi-square gate on the NIS (inf: none).
    reinit_after : int or None
        Re-initialize the pose from the APR after this many consecutive rejections.

    Returns
    -------
    CVPass
        ``loglik`` sums ``-1/2 (log det S + min(NIS, threshold) + 6 log 2 pi)`` over the measurements.
    """
    B, N = valid.shape
    q = np.broadcast_to(np.asarray(acceleration, float), (B, 2))
    first = np.argmax(valid, axis=1)
    X = np.empty((B, N, 4, 4))
    v = np.zeros((B, N, 6))
    P = np.empty((B, N, 12, 12))
    X_prior, v_prior, P_prior = np.empty_like(X), np.zeros_like(v), np.empty_like(P)
    F_all, Q_all = np.tile(np.eye(12), (B, N, 1, 1)), np.zeros((B, N, 12, 12))
    nis, accepted, loglik = np.full((B, N), np.nan), np.zeros((B, N), bool), np.zeros(B)
    rejected = np.zeros(B, int)
    x, vel, cov = Z[np.arange(B), first], np.zeros((B, 6)), initial_covariance(B)
    for k in range(N):
        if k > 0:
            x, cov, F, Q = cv_predict(x, vel, cov, dt[:, k - 1], q)
            F_all[:, k], Q_all[:, k] = F, Q
        X_prior[:, k], v_prior[:, k], P_prior[:, k] = x, vel, cov
        measured = valid[:, k]
        if measured.any():
            x, vel, cov, nis_k, ok, ll = cv_update(x, vel, cov, Z[:, k], R[:, k], measured, threshold)
            nis[:, k] = np.where(measured, nis_k, np.nan)
            accepted[:, k] = ok
            loglik += np.where(measured, ll, 0.0)
            rejected, restart = after_update(rejected, measured, ok, reinit_after)
            if restart.any():
                x = np.where(restart[:, None, None], Z[:, k], x)
                fresh = initial_covariance(B)
                fresh[:, :6, :6] = R[:, k]
                cov = np.where(restart[:, None, None], fresh, cov)
                vel = np.where(restart[:, None], 0.0, vel)
        X[:, k], v[:, k], P[:, k] = x, vel, cov
    return CVPass(X, v, P, nis, accepted, loglik, X_prior, v_prior, P_prior, F_all, Q_all)


def cv_predict(
    x: FloatArray, vel: FloatArray, cov: FloatArray, dt: FloatArray, q: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The motion step of a batch: (X^-, P^-, F, Q) of poses x (B, 4, 4), velocities vel (B, 6), covariances
    cov (B, 12, 12) over dt (B,) with densities q (B, 2); the velocity's prediction is itself."""
    B = len(x)
    xi = vel * dt[:, None]  # xi = v dt
    U = _se3.exp(xi)
    J = _se3.jr(xi)
    F = np.tile(np.eye(12), (B, 1, 1))
    F[:, :6, :6] = _se3.adjoint(_se3.inverse(U))  # Ad(U^-1)
    F[:, :6, 6:] = J * dt[:, None, None]  # Jr(xi) dt
    M = _blockdiag(J, np.tile(np.eye(6), (B, 1, 1)))
    Q = M @ _white_acceleration(q, dt) @ transpose(M)  # Q = M Qc M^T
    return x @ U, symmetric(F @ cov @ transpose(F) + Q), F, Q  # X^- = X U, P^- = F P F^T + Q


def cv_update(
    x: FloatArray, vel: FloatArray, cov: FloatArray, Z: FloatArray, R: FloatArray, measured: np.ndarray,
    threshold: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, np.ndarray, FloatArray]:  # fmt: skip
    """The APR correction of a batch: (x, vel, cov, nis, accepted, loglik); rows where ``measured`` is False
    are left as they are."""
    B = len(x)
    safe_Z = np.where(measured[:, None, None], Z, x)
    safe_R = np.where(measured[:, None, None], R, np.eye(6))
    r = _se3.log(_se3.inverse(x) @ safe_Z)  # r = Log((X^-)^-1 Z)
    H = np.zeros((B, 6, 12))
    H[:, :, :6] = _se3.jl_inv(r)  # H = [Jl^-1(r), 0]
    S = symmetric(H @ cov @ transpose(H) + safe_R)  # S = H P^- H^T + R
    K = transpose(np.linalg.solve(S, H @ cov))  # K = P^- H^T S^-1
    Sr = np.linalg.solve(S, r[..., None])[..., 0]
    nis = np.einsum("bi,bi->b", r, Sr)  # r^T S^-1 r
    _, logdet = np.linalg.slogdet(S)
    loglik = -0.5 * (logdet + np.minimum(nis, threshold) + 6 * _LOG_2PI)  # a rejected one: at the gate
    ok = measured & (nis <= threshold)
    delta = np.einsum("bij,bj->bi", K, r)  # delta = K r
    I_KH = np.eye(12) - K @ H
    posterior = I_KH @ cov @ transpose(I_KH) + K @ safe_R @ transpose(K)  # Joseph form
    reset = _blockdiag(_se3.jr(delta[:, :6]), np.tile(np.eye(6), (B, 1, 1)))
    posterior = symmetric(reset @ posterior @ transpose(reset))  # to the chart of the corrected pose
    x = np.where(ok[:, None, None], x @ _se3.exp(delta[:, :6]), x)  # X = X^- Exp(delta_x)
    vel = np.where(ok[:, None], vel + delta[:, 6:], vel)  # v = v^- + delta_v
    cov = np.where(ok[:, None, None], posterior, cov)
    return x, vel, cov, nis, ok, loglik


def cv_step(
    state: tuple | None, Z: FloatArray, R: FloatArray, dt: float, acceleration: ArrayLike, threshold: float,
    reinit_after: int | None, rejections: int,
) -> tuple[tuple, tuple, float, bool, int]:  # fmt: skip
    """One frame of :func:`cv_forward` for one sequence (a frame-by-frame loop's step).

    Parameters
    ----------
    state : (x (1, 4, 4), vel (1, 6), cov (1, 12, 12)) or None
        The filter after the frame before; None at the first frame (the vague start).
    Z, R : ndarray of shape (1, 4, 4), (1, 6, 6)
        The frame's APR pose and tangent covariance.
    dt : float
        Seconds since the frame before.
    acceleration : (float, float)
    threshold, reinit_after, rejections
        The gate's NIS bound, the re-initialization count and the rejections so far.

    Returns
    -------
    state : tuple
        The filter after this frame.
    row : tuple
        (X, v, P, X^-, v^-, P^-, F, Q) of the frame, for :func:`cv_window_smoothed`.
    nis : float
    accepted : bool
    rejections : int
    """
    if state is None:
        x, vel, cov = Z.copy(), np.zeros((1, 6)), initial_covariance(1)
        F, Q = np.eye(12)[None], np.zeros((1, 12, 12))
    else:
        x, vel, cov = state
        x, cov, F, Q = cv_predict(x, vel, cov, np.array([dt]), np.asarray(acceleration, float)[None])
    x_prior, v_prior, p_prior = x.copy(), vel.copy(), cov.copy()
    x, vel, cov, nis, ok, _ = cv_update(x, vel, cov, Z, R, np.ones(1, bool), threshold)
    count, reset = after_update(rejections, True, ok[0], reinit_after)
    if reset:
        x, vel = Z.copy(), np.zeros((1, 6))
        cov = initial_covariance(1)
        cov[:, :6, :6] = R
        F = np.zeros_like(F)  # the smoother's chain breaks at a restart (forward.without_restarted_motions)
    row = (x[0], vel[0], cov[0], x_prior[0], v_prior[0], p_prior[0], F[0], Q[0])
    return (x, vel, cov), row, float(nis[0]), bool(ok[0]), int(count)


def cv_window_smoothed(rows: list) -> tuple[FloatArray, FloatArray]:
    """The smoothed pose (4, 4) and covariance (6, 6) of the first frame of a window of :func:`cv_step`
    rows: the RTS smoother over the window alone (:func:`cv_smooth`)."""
    X, v, P, X_prior, v_prior, P_prior, F, Q = (np.stack(a)[None] for a in zip(*rows, strict=True))
    nothing = np.zeros((1, len(rows)))
    Xs, _, Ps = cv_smooth(CVPass(X, v, P, nothing, nothing.astype(bool), np.zeros(1), X_prior, v_prior, P_prior, F, Q))
    return Xs[0, 0], Ps[0, 0, :6, :6]


def cv_smooth(forward: CVPass, growth_bound: float = 2.0) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The RTS smoother over a constant-velocity forward pass: smoothed X (B, N, 4, 4), v (B, N, 6) and
    P (B, N, 12, 12). As :func:`vkfpos_filter.filtering.smoother.rts_smooth` (Joseph-form conditional, chart
    transports on the pose block, the same growth bound)."""
    X, v, P = forward.X.copy(), forward.v.copy(), forward.P.copy()
    B, N = X.shape[:2]
    eye6 = np.tile(np.eye(6), (B, 1, 1))
    for k in range(N - 2, -1, -1):
        F, Q, P_prior = forward.F[:, k + 1], forward.Q[:, k + 1], forward.P_prior[:, k + 1]
        Pk = forward.P[:, k]
        G = transpose(np.linalg.solve(P_prior, F @ Pk))  # G = P F^T (P^-)^-1
        Delta = np.concatenate(
            (_se3.log(_se3.inverse(forward.X_prior[:, k + 1]) @ X[:, k + 1]), v[:, k + 1] - forward.v_prior[:, k + 1]),
            axis=-1,
        )  # the smoothed correction at k+1
        d = np.einsum("bij,bj->bi", G, Delta)
        X[:, k] = forward.X[:, k] @ _se3.exp(d[:, :6])  # Xs_k = X_k Exp(d_x)
        v[:, k] = forward.v[:, k] + d[:, 6:]  # vs_k = v_k + d_v
        Jd = _blockdiag(_se3.jr(d[:, :6]), eye6)
        A = Jd @ G @ _blockdiag(_se3.jr_inv(Delta[:, :6]), eye6)
        I_GF = np.eye(12) - G @ F
        conditional = I_GF @ Pk @ transpose(I_GF) + G @ Q @ transpose(G)  # Joseph form
        Ps = symmetric(A @ P[:, k + 1] @ transpose(A) + Jd @ conditional @ transpose(Jd))
        U = symmetric(Jd @ Pk @ transpose(Jd))  # the filtered covariance at Xs_k
        kept = (np.linalg.eigvalsh(Ps)[:, 0] > 0) & (np.linalg.eigvalsh(growth_bound * U - Ps)[:, 0] > 0)
        P[:, k] = np.where(kept[:, None, None], Ps, U)
    return X, v, P
