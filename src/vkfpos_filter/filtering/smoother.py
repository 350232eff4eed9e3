"""Rauch-Tung-Striebel smoother on SE(3) over a forward EKF pass.

Index convention (shared with :mod:`vkfpos_filter.filtering.ekf`): ``X[k], P[k]`` are the
filtered pose and covariance at frame k, ``X_prior[k], P_prior[k]`` the
prediction of frame k from frame k-1, ``F[k] = Ad(U_k^-1)`` the Jacobian of
that prediction and ``Q[k]`` the covariance of its motion (index 0 of ``X_prior``,
``P_prior``, ``F`` and ``Q`` is unused).

Backwards from the last frame, with ``Xs, Ps`` the smoothed estimate::

    G_k   = P_k F_{k+1}^T (P^-_{k+1})^-1
    Delta = Log((X^-_{k+1})^-1 Xs_{k+1})           # smoothed correction at k+1
    d_k   = G_k Delta
    Xs_k  = X_k Exp(d_k)
    Ps_k  = Jr(d_k) [P_k + G_k (Jr^-1(Delta) Ps_{k+1} Jr^-1(Delta)^T - P^-_{k+1}) G_k^T] Jr(d_k)^T

computed as ``A Ps_{k+1} A^T + Jr(d_k) B_k Jr(d_k)^T`` with ``A = Jr(d_k) G_k Jr^-1(Delta)`` and
``B_k = P_k - G_k P^-_{k+1} G_k^T`` (the covariance of frame k given frame k+1) in Joseph form,
``B_k = (I - G_k F_{k+1}) P_k (I - G_k F_{k+1})^T + G_k Q_{k+1} G_k^T``: equal in exact arithmetic
(``P^- = F P F^T + Q``), a sum of positive semidefinite terms in floating point, where the
difference loses definiteness once the variances span many orders of magnitude.

The Jacobians carry each covariance into the chart where it is used:
``Jr^-1(Delta)`` takes ``Ps_{k+1}`` (tangent at ``Xs_{k+1}``) to the tangent at
``X^-_{k+1}``, and ``Jr(d_k)`` takes the result from the tangent at ``X_k`` to
the tangent at ``Xs_k``.

Where these first-order transports fail (rotation errors near pi, or a forward pass that
rejected most measurements, so that ``Delta`` and ``d_k`` are large), the recursion can grow
without bound, although in exact Gaussian smoothing ``Ps_k <= Jr(d_k) P_k Jr(d_k)^T``. So
``Ps_k`` is kept only while it and ``GROWTH_BOUND Jr(d_k) P_k Jr(d_k)^T - Ps_k`` are positive
definite; otherwise frame k takes the filtered covariance carried to ``Xs_k`` (or ``P_k`` itself
where ``Jr(d_k)`` is singular, at ``|d_k|`` = 2 pi), which bounds the recursion. The healthy runs
of the test suite never reach the bound.

A restart breaks the chain. Where the forward pass restarted from the APR at frame k + 1 (it rejected
``reinit_after`` APRs in a row and judged its own state wrong: :func:`vkfpos_filter.filtering.forward.after_update`),
the sequence functions take the motion into that frame out, ``F_{k+1} = 0``
(:func:`vkfpos_filter.filtering.forward.without_restarted_motions`; the Localizer's fixed-lag window and the
constant-velocity smoother do the same). Then ``G_k = 0``, so ``Xs_k = X_k`` and ``Ps_k = P_k``: the frames
before are smoothed as the sequence that ends at frame k, and the jump the restart makes is not carried
back through the chain the filter gave up on. (The EM passes of :mod:`vkfpos_filter.noise.scales` smooth the
chain whole.)

The gains depend only on the forward pass, so they
are computed for every frame at once; only the mean and the covariance
recursions run frame by frame; :mod:`vkfpos_filter._kernels.smoother` is the compiled twin of
:func:`rts_smooth` that the sequence functions use.
"""

from __future__ import annotations

import numpy as np

from .._typing import FloatArray
from ..lie import _se3
from ..lie._arrays import transpose

__all__ = ["rts_smooth", "gains", "GROWTH_BOUND"]

#: How far (a factor on the filtered covariance) the smoothed covariance may exceed the filtered one.
GROWTH_BOUND = 2.0


def _smallest_eigenvalue(S):
    return np.linalg.eigvalsh(S)[..., 0]


def gains(P: FloatArray, P_prior: FloatArray, F: FloatArray) -> FloatArray:
    """G_k = P_k F_{k+1}^T (P^-_{k+1})^-1 for k = 0..N-2: (..., N - 1, 6, 6) of (..., N, 6, 6) inputs.

    Solved as ((P^-_{k+1})^-1 F_{k+1} P_k)^T (P and P^- are symmetric).
    """
    return transpose(np.linalg.solve(P_prior[..., 1:, :, :], F[..., 1:, :, :] @ P[..., :-1, :, :]))


def _backward_conditional(P, G, F, Q):
    """B = (I - G F) P (I - G F)^T + G Q G^T = P - G P^- G^T (Joseph form)."""
    I_GF = np.eye(6) - G @ F
    return I_GF @ P @ transpose(I_GF) + G @ Q @ transpose(G)


def rts_smooth(
    X: FloatArray, P: FloatArray, X_prior: FloatArray, P_prior: FloatArray, F: FloatArray, Q: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Smooth a forward pass (numpy; the sequence functions run its compiled twin).

    Parameters
    ----------
    X : ndarray of shape (..., N, 4, 4)
        Filtered poses; leading axes batch sequences, time is the axis before the matrices.
    P : ndarray of shape (..., N, 6, 6)
        Filtered covariances (right tangent, (rho, theta)).
    X_prior : ndarray of shape (..., N, 4, 4)
        Predicted poses (index 0 unused).
    P_prior : ndarray of shape (..., N, 6, 6)
        Predicted covariances (index 0 unused).
    F : ndarray of shape (..., N, 6, 6)
        ``F[k] = Ad(U_k^-1)`` (index 0 unused).
    Q : ndarray of shape (..., N, 6, 6)
        Covariance of the motion into frame k (index 0 unused).

    Returns
    -------
    Xs : ndarray of shape (..., N, 4, 4)
    Ps : ndarray of shape (..., N, 6, 6)
    """
    N = X.shape[-3]
    Xs, Ps = X.copy(), P.copy()
    if N < 2:
        return Xs, Ps
    G = gains(P, P_prior, F)
    X_prior_inv = _se3.inverse(X_prior[..., 1:, :, :])
    for k in range(N - 2, -1, -1):
        Delta = _se3.log(X_prior_inv[..., k, :, :] @ Xs[..., k + 1, :, :])  # Log((X^-_{k+1})^-1 Xs_{k+1})
        d = np.einsum("...ij,...j->...i", G[..., k, :, :], Delta)  # d_k = G_k Delta
        Xs[..., k, :, :] = X[..., k, :, :] @ _se3.exp(d)  # Xs_k = X_k Exp(d_k)
        Jr_d = _se3.jr(d)
        A = Jr_d @ G[..., k, :, :] @ _se3.jr_inv(Delta)  # Jr(d_k) G_k Jr^-1(Delta)
        B = Jr_d @ _backward_conditional(P[..., k, :, :], G[..., k, :, :], F[..., k + 1, :, :], Q[..., k + 1, :, :])
        B = B @ transpose(Jr_d)  # Jr(d_k) B_k Jr(d_k)^T
        Ps_k = A @ Ps[..., k + 1, :, :] @ transpose(A) + B
        Ps_k = 0.5 * (Ps_k + transpose(Ps_k))
        U = Jr_d @ P[..., k, :, :] @ transpose(Jr_d)  # the filtered covariance at Xs_k
        U = 0.5 * (U + transpose(U))
        kept = (_smallest_eigenvalue(Ps_k) > 0) & (_smallest_eigenvalue(GROWTH_BOUND * U - Ps_k) > 0)
        fallback = np.where((_smallest_eigenvalue(U) > 0)[..., None, None], U, P[..., k, :, :])
        Ps[..., k, :, :] = np.where(kept[..., None, None], Ps_k, fallback)
    return Xs, Ps
