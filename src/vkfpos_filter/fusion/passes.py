"""The passes over the filter's inputs: the forward pass of the chosen estimator on the chosen backend, the
smoother behind it, dead-reckoning back-fill, and the pass turned back into trajectories.

Memory, measured per sequence-step (``tracemalloc``, 200-frame sequences): the results take about 440 B
(pose, covariance, NIS); the fixed-noise filter peaks at about 0.6 KB and the smoother at about 2.7 KB
(:data:`WORKING_BYTES_PER_STEP`), and a fixed-noise batch is run in chunks of sequences that keep the
working arrays under :data:`WORKING_MEMORY` (:func:`chunk_size`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..data.trajectory import Trajectory
from ..filtering.forward import CVPass, ForwardPass, forward_pass, without_restarted_motions
from ..lie import _se3

if TYPE_CHECKING:
    from ..data.predictions import Predictions
    from ..noise.em import NoiseScales
    from .backends import Backend
    from .inputs import Inputs
    from .options import FilterOptions

__all__ = ["chunk_size", "run_forward", "motion_terms", "smoothed", "backfill", "trajectories", "joined",
           "WORKING_MEMORY", "WORKING_BYTES_PER_STEP"]  # fmt: skip

#: Bytes of working arrays a fixed-noise batch may take at once (about 2.7 KB a sequence-step smoothed).
WORKING_MEMORY = 512 * 2**20
#: Peak working bytes a sequence-step, filtered (False) or smoothed (True).
WORKING_BYTES_PER_STEP = {False: 600, True: 2700}


def chunk_size(frames: int, smooth: bool) -> int:
    """How many fixed-noise sequences of ``frames`` frames run at once within :data:`WORKING_MEMORY`."""
    return max(1, WORKING_MEMORY // (WORKING_BYTES_PER_STEP[smooth] * frames))


def run_forward(
    apr: Inputs, valid: np.ndarray, rpr: Inputs, options: FilterOptions, keep_priors: bool, backend: Backend
) -> ForwardPass:
    """The forward pass of ``options.estimator`` over batch-major inputs: a ForwardPass."""
    if options.estimator == "ekf":
        return backend.vector_forward(apr, valid, rpr, options, keep_priors)
    from ..filtering.ukf import UnscentedSE3Filter

    def make_filter():
        return UnscentedSE3Filter(gate=options.gate, reinit_after=options.reinit_after)

    Z, R = backend.pose_inputs(*apr)
    U, Q = backend.pose_inputs(*rpr)
    return forward_pass(make_filter, Z, R, valid, U, Q)


def motion_terms(rpr: Inputs, backend: Backend) -> tuple[np.ndarray, np.ndarray]:
    """F_k = Ad(U_k^-1) and the motions' covariances Q_k, (B, N, 6, 6) each, as the smoother indexes them
    (index 0 unused)."""
    U, Q = backend.pose_inputs(*rpr)
    first = np.broadcast_to(np.eye(6), (U.shape[0], 1, 6, 6))
    return np.concatenate((first, backend.adjoint_inverse(U)), axis=1), np.concatenate((first, Q), axis=1)


def smoothed(forward: ForwardPass, rpr: Inputs, backend: Backend, *, breaks: bool = True) -> ForwardPass:
    """The forward pass with X, P replaced by the RTS smoother's, its chain broken where the pass restarted
    (``breaks``; EM's E-step smooths it whole, as its cross-covariances take it)."""
    F, Q = motion_terms(rpr, backend)
    assert forward.X_prior is not None  # a pass to be smoothed keeps its priors
    if breaks:
        F = without_restarted_motions(F, forward.accepted, forward.X, forward.X_prior)
    Xs, Ps = backend.rts_smooth(forward.X, forward.P, forward.X_prior, forward.P_prior, F, Q)
    return forward._replace(X=Xs, P=Ps)


def backfill(forward: ForwardPass, rpr: Inputs, backend: Backend) -> None:
    """Dead-reckon frames before each sequence's first APR backwards: X_k = X_{k+1} U_k^-1, in place."""
    X, P, start = forward.X, forward.P, forward.start
    for b in np.flatnonzero(start > 0):
        U, Q = backend.pose_inputs(rpr.pose[b : b + 1, : start[b]], rpr.var[b : b + 1, : start[b]])
        for k in range(start[b] - 1, -1, -1):
            Ad = _se3.adjoint(U[0, k])
            X[b, k] = X[b, k + 1] @ _se3.inverse(U[0, k])
            P[b, k] = Ad @ (P[b, k + 1] + Q[0, k]) @ Ad.T  # X_k Exp(Ad(U)(e - w)) to first order


def trajectories(batch: list[Predictions], forward: ForwardPass, noise: NoiseScales | None = None) -> list[Trajectory]:
    """Trajectories of a batch-major pass, each a contiguous block of its own."""
    X, P, nis, accepted = (np.ascontiguousarray(a) for a in forward[:4])
    times = np.stack([p.timestamps for p in batch])
    return [Trajectory(times[b], X[b], P[b], nis[b], accepted[b], noise) for b in range(len(batch))]


def joined(pieces: list, bounds: list[int]) -> CVPass:
    """One pass of causal pieces: frames bounds[i] .. bounds[i+1] - 1 from pieces[i] (passes of one type)."""
    spans = list(zip(pieces, bounds[:-1], bounds[1:], strict=True))
    keys = ("X", "P", "nis", "accepted")
    return pieces[-1]._replace(**{k: np.concatenate([getattr(p, k)[:, lo:hi] for p, lo, hi in spans], 1) for k in keys})
