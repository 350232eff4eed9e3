"""The forward pass over whole sequences: its result types and the sequence policy, written once.

The policy: each sequence starts at its first frame with an APR (frames before it wait there and are
back-filled later by dead-reckoning); every later frame is predicted with the RPR (or the
constant-velocity prior) and, where it has an APR, corrected, subject to the chi-square gate
(:func:`gate_threshold`); after ``reinit_after`` consecutive rejections the filter restarts from the APR
(:func:`after_update`). :func:`forward_pass` runs any filter of the :class:`~vkfpos_filter.filtering.ekf.FixedNoiseEKF`
interface under it (the numpy EKF, the UKF); the EKF, the constant-velocity filter and the
:class:`~vkfpos_filter.localization.localizer.Localizer` count rejections with :func:`after_update`, and the compiled
kernels (:mod:`vkfpos_filter._kernels`) run the same policy inline and are tested against the numpy
references.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from .._typing import ArrayLike, FloatArray

__all__ = [
    "ForwardPass", "CVPass", "forward_pass", "gate_threshold", "check_gate", "check_count", "check_policy",
    "after_update", "restarted", "without_restarted_motions", "rejections_at_end", "initial_covariance",
    "DEFAULT_GATE", "DEFAULT_REINIT_AFTER", "ITERATION_TOL", "INITIAL_STD",
]  # fmt: skip

#: Default chi-square gate probability. A consistent APR is rejected on 0.1 % of
#: the frames, while errors beyond ~4.7 sigma (NIS > 22.5) are refused.
DEFAULT_GATE = 0.999
#: Default number of consecutive rejected APR updates after which the filter is
#: re-initialized from the APR (a third of a second at 30 fps).
DEFAULT_REINIT_AFTER = 10
#: The iterated update stops when no component of the correction moves by more than this.
ITERATION_TOL = 1e-12
#: The constant-velocity filter's vague start: standard deviations of position (m), rotation (rad),
#: velocity (m/s) and angular rate (rad/s).
INITIAL_STD = (10.0, np.pi, 2.0, 2.0)


def check_gate(probability: float | None) -> None:
    """Raise an InputError unless ``probability`` is None (no gate) or in (0, 1)."""
    number = isinstance(probability, int | float | np.floating) and not isinstance(probability, bool)
    if probability is not None and not number:
        raise InputError(f"gate probability must be a number in (0, 1) or None, got {probability!r}")
    if probability is not None and not 0.0 < probability < 1.0:
        raise InputError(f"gate probability must lie in (0, 1), got {probability}")


def check_count(value: object, name: str, *, none: bool = False) -> None:
    """Raise an InputError naming ``name`` unless ``value`` is a whole number >= 1 (or None where ``none``)."""
    if value is None and none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer | float) or value != int(value) or value < 1:
        also = " or None" if none else ""
        raise InputError(f"`{name}` must be a whole number >= 1{also}, got {value!r}")


def check_policy(gate: float | None, reinit_after: int | None, iterations: int) -> None:
    """The sequence policy's settings checked: the gate (:func:`check_gate`), ``reinit_after`` and
    ``iterations``."""
    check_gate(gate)
    check_count(reinit_after, "reinit_after", none=True)
    check_count(iterations, "iterations")


def gate_threshold(probability: float | None) -> float:
    """NIS threshold of a chi-square gate with 6 dof (inf when ``probability`` is None)."""
    check_gate(probability)
    if probability is None:
        return np.inf
    from .._chi2 import ppf  # scipy.special: imported when a filter first needs it

    return float(ppf(probability, 6))


def after_update(
    rejections: ArrayLike, measured: ArrayLike, accepted: ArrayLike, reinit_after: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """The count of consecutive rejected APR updates after a frame, and where the filter restarts.

    Parameters
    ----------
    rejections : int or ndarray of int, shape (...)
        Consecutive rejections before this frame.
    measured, accepted : bool or ndarray of bool, shape (...)
        The frame had an APR; its update passed the gate.
    reinit_after : int or None
        Restart from the APR at this many rejections (None: never).

    Returns
    -------
    rejections : ndarray of int, shape (...)
        0 after an accepted update or a restart.
    reset : ndarray of bool, shape (...)
        Restart from this frame's APR (its pose and covariance).
    """
    rejections = np.where(accepted, 0, rejections + np.logical_and(measured, np.logical_not(accepted)))
    if reinit_after is None:
        return rejections, np.zeros_like(accepted)
    reset = rejections >= reinit_after
    return np.where(reset, 0, rejections), reset


def restarted(accepted: np.ndarray, X: np.ndarray, X_prior: np.ndarray) -> np.ndarray:
    """The frames (B, N) at which a forward pass restarted from the APR (:func:`after_update`'s reset): its
    update not accepted, yet the state is not the prediction (a rejected update leaves the prediction)."""
    return ~accepted & np.any(X != X_prior, axis=(-1, -2))


def without_restarted_motions(F: np.ndarray, accepted: np.ndarray, X: np.ndarray, X_prior: np.ndarray) -> np.ndarray:
    """The smoother's ``F`` (B, N, n, n) with the motion into each restarted frame (:func:`restarted`) taken
    out, which breaks the smoother's chain there (:mod:`vkfpos_filter.filtering.smoother`)."""
    return np.where(restarted(accepted, X, X_prior)[..., None, None], 0.0, F)


def rejections_at_end(accepted: np.ndarray, valid: np.ndarray, reinit_after: int | None) -> np.ndarray:
    """The rejection count (B,) that :func:`after_update` reaches after the last frame of a pass whose
    accepted and valid (B, N) are given (each sequence accepts its first frame)."""
    N = accepted.shape[1]
    last = N - 1 - np.argmax(accepted[:, ::-1], axis=1)  # each sequence's last accepted update
    rejections = np.sum(valid & ~accepted & (np.arange(N) > last[:, None]), axis=1)  # consecutive, since it
    return rejections % reinit_after if reinit_after else rejections


def initial_covariance(batch: int) -> FloatArray:
    """The constant-velocity filter's vague start (batch, 12, 12) (:data:`INITIAL_STD`)."""
    pos, rot, vel, rate = INITIAL_STD
    return np.tile(np.diag(np.repeat(np.square([pos, rot, vel, rate]), 3)), (batch, 1, 1))


class ForwardPass(NamedTuple):
    """A forward pass over B sequences of N frames, batch-major.

    Attributes
    ----------
    X, P : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        Filtered poses and covariances (right tangent, (rho, theta)).
    nis : ndarray of shape (B, N)
        NIS of each APR update (NaN where none was tried).
    accepted : ndarray of bool, shape (B, N)
        The APR of the frame was applied (true at the start frame).
    X_prior, P_prior : ndarray of shape (B, N, 4, 4), (B, N, 6, 6), or None
        Predictions, for the smoother (index 0 and frames up to the start hold the start state).
    start : ndarray of int, shape (B,)
        First frame with an APR.
    """

    X: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    X_prior: np.ndarray | None
    P_prior: np.ndarray | None
    start: np.ndarray


class CVPass(NamedTuple):
    """A constant-velocity forward pass (:mod:`vkfpos_filter.filtering.constant_velocity`): filtered X (B, N, 4, 4),
    v (B, N, 6), P (B, N, 12, 12), NIS and accepted (B, N), the log-likelihood of the innovations (B,), and
    for the smoother the priors X^-, v^-, P^-, F and Q (index 0 unused)."""

    X: np.ndarray
    v: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    loglik: np.ndarray
    X_prior: np.ndarray
    v_prior: np.ndarray
    P_prior: np.ndarray
    F: np.ndarray
    Q: np.ndarray


def forward_pass(
    make_filter: Callable[[], Any], Z: FloatArray, R: FloatArray, valid: np.ndarray, U: FloatArray, Q: FloatArray
) -> ForwardPass:
    """Run one filter per sequence under the sequence policy.

    Parameters
    ----------
    make_filter : callable
        Returns a fresh filter with ``initialize``, ``predict``, ``update``, ``pose``, ``cov``
        (:class:`~vkfpos_filter.filtering.ekf.FixedNoiseEKF` or
        :class:`~vkfpos_filter.filtering.ukf.UnscentedSE3Filter`).
    Z, R : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        APR poses and tangent covariances (ignored where not valid).
    valid : ndarray of bool, shape (B, N)
        Frames with an APR; each sequence needs at least one.
    U, Q : ndarray of shape (B, N - 1, 4, 4), (B, N - 1, 6, 6)
        RPR motions k -> k + 1 and their tangent covariances.

    Returns
    -------
    ForwardPass
    """
    B, N = valid.shape
    start = np.argmax(valid, axis=1)
    X, P = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    X_prior, P_prior = np.empty((B, N, 4, 4)), np.empty((B, N, 6, 6))
    nis, accepted = np.full((B, N), np.nan), np.zeros((B, N), bool)
    for b in range(B):
        f = make_filter()
        f.initialize(Z[b, start[b]], R[b, start[b]])
        accepted[b, start[b]] = True
        for k in range(N):
            if k > start[b]:
                f.predict(U[b, k - 1], Q[b, k - 1])
            X_prior[b, k], P_prior[b, k] = f.pose, f.cov
            if k > start[b] and valid[b, k]:
                info = f.update(Z[b, k], R[b, k])
                accepted[b, k], nis[b, k] = info.accepted, info.nis
            X[b, k], P[b, k] = f.pose, f.cov
    return ForwardPass(X, P, nis, accepted, X_prior, P_prior, start)
