"""Learning the noise: the refit schedule, the causal refits, the EM drivers and an adaptive step filter.

With ``noise="adaptive"`` the networks' covariances are scaled by factors learned from the predictions
(:mod:`vkfpos_filter.noise.scales`: EM on the RTS smoother; :func:`vkfpos_filter.noise.motion.learn_motion_noise`
for an APR alone). The offline smoother learns them on the whole sequence (:func:`learn_noise`). The
causal filter cannot look ahead, so it refits them on the frames before each refit frame c of
:func:`~vkfpos_filter.fusion.refit_schedule.refit_frames` (40, 80, 160, ...) and takes the factors up at
the fixed later frame :func:`~vkfpos_filter.fusion.refit_schedule.take_up_frame` (c + c / 8: 45, 90, 180,
...): frames before the first take-up use the options' factors, and frames from one take-up on (to the
next) those learned on frames 0 .. c - 1, as a filter run with them from the first frame gives them (the
frames so far are filtered again: one compiled pass, about 3 us a frame). The c / 8 frames between a refit
frame and its take-up is the time an online filter has to learn on a thread
(:class:`vkfpos_filter.localization.localizer.Localizer`) without its estimates depending on when the
thread finishes. Every estimate depends on earlier frames only. A refit waits while some sequence of a
batch has no APR yet (:func:`~vkfpos_filter.fusion.refit_schedule.causal_spans`). The schedule itself is
written once, in :mod:`vkfpos_filter.fusion.refit_schedule`.

Refits are incremental (:func:`incremental`): from the refit at 320 on (once the last fit's evidence spans
``MIN_EVIDENCE_FRAMES``), each runs EM on the frames since the last one only, starting from its fit, with
the evidence of the earlier frames carried as sufficient statistics
(:class:`vkfpos_filter.noise.em.Evidence`: their expected normalized squared residuals at their last E-step,
incremental EM after Neal & Hinton 1998). Every frame's E-step runs in one refit, so all refits together
cost about one fit on the whole sequence (a sequence of N frames, about 25 us a frame of E-steps: 4-7 EM
steps a refit from the last fit, against 17-68 from scratch).

A refit moves the factors away from the networks' variances only where the data reject those, and the
RPR-to-APR ratio only where the data reject the networks' ratio (:func:`vkfpos_filter.noise.scales.learn_scales`:
likelihood-ratio tests at the 99.9 % level); it starts EM from the last fit where that was identified. Where it
leaves the APR's persistence unresolved, the covariances allow for it
(:func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`).

:func:`adaptive_forward` (whole sequences), :class:`EKF` (a predict and an update a frame) and
:class:`vkfpos_filter.localization.localizer.Localizer` (images) all follow this schedule and give the same
estimates on the same inputs.

Two step filters, two names: :class:`vkfpos_filter.filtering.ekf.FixedNoiseEKF` is the textbook filter, a
predict and an update with the Q and R it is given and no memory of the frames before; :class:`EKF`
(``vkfpos_filter.EKF``) is that filter with a noise policy, ``"fixed"`` or ``"adaptive"``, which keeps the
inputs so far, refits on them and refilters them. The policy needs the sequence, the textbook step does
not, so the learning lives here in the wing that owns the schedule and the equations stay in
:mod:`vkfpos_filter.filtering`, which imports nothing of the noise learning.
"""

from __future__ import annotations

from itertools import groupby
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..filtering.ekf import FixedNoiseEKF, UpdateInfo, as_covariance
from ..filtering.forward import DEFAULT_GATE, DEFAULT_REINIT_AFTER, ForwardPass, check_count, rejections_at_end
from ..lie import _se3
from ..lie._arrays import as_pose
from ..lie.gaussian import scale_blocks, variance_scale
from ..noise.em import DEFAULT_EM_ITERATIONS, NoiseScales
from ..noise.motion import learn_motion_noise
from ..noise.persistent_errors import persistent_covariance
from ..noise.scales import learn_scales
from .backends import choose
from .inputs import as_batch, prefix, rescaled, resolve_options, rows, vector_inputs
from .options import FilterOptions
from .passes import motion_terms, run_forward, smoothed
from .refit_schedule import CausalRefits, scheduled_fits

if TYPE_CHECKING:
    from collections.abc import Callable

    from .._typing import ArrayLike
    from ..data.predictions import PredictionsBatch
    from ..noise.em import Evidence
    from ..noise.motion import MotionNoise
    from .backends import Backend
    from .inputs import Inputs

__all__ = [
    "EKF", "learn_noise", "learned_scales", "learned_tangent_scales", "refit_scales", "incremental",
    "learned_motion", "adaptive_forward", "with_persistent_apr", "MIN_EVIDENCE_FRAMES",
]  # fmt: skip

#: Refits learn on their new frames only once the last fit's evidence spans this many frames (:func:`incremental`).
MIN_EVIDENCE_FRAMES = 160


def learned_scales(
    apr: Inputs, valid: np.ndarray, rpr: Inputs, options: FilterOptions, backend: Backend,
    previous: NoiseScales | None = None, carried: Evidence | None = None, keep_evidence: bool = False,
) -> NoiseScales:  # fmt: skip
    """EM (:func:`vkfpos_filter.noise.scales.learn_scales`, whose arguments ``previous``, ``carried`` and
    ``keep_evidence`` are) on unscaled batch-major inputs, from options' factors."""

    def forward(apr_scale, rpr_scale, run_options):
        return run_forward(rescaled(apr, apr_scale), valid, rescaled(rpr, rpr_scale), run_options, True, backend)

    def smoothed_pass(passed, rpr_scale):
        return smoothed(passed, rescaled(rpr, rpr_scale), backend, breaks=False)

    inputs = (*backend.pose_inputs(*apr), valid, *backend.pose_inputs(*rpr))
    F = motion_terms(rpr, backend)[0]
    return _em_scales(forward, smoothed_pass, inputs, F, options, backend, previous, carried, keep_evidence)


def learned_tangent_scales(
    Z: np.ndarray, R: np.ndarray, valid: np.ndarray, U: np.ndarray, Q: np.ndarray, options: FilterOptions,
    backend: Backend, previous: NoiseScales | None = None, carried: Evidence | None = None,
    keep_evidence: bool = False,
) -> NoiseScales:  # fmt: skip
    """:func:`learned_scales` on unscaled tangent inputs (B, N, ...) of any covariance structure, as
    :class:`EKF` takes them (sequences that start at their first frame)."""
    first = np.broadcast_to(np.eye(6), (U.shape[0], 1, 6, 6))
    F = np.concatenate((first, backend.adjoint_inverse(U)), axis=1)
    Q_padded = np.concatenate((first, Q), axis=1)

    def forward(apr_scale, rpr_scale, run_options):
        return backend.tangent_forward(Z, scale_blocks(R, apr_scale), valid, U, scale_blocks(Q, rpr_scale), run_options)

    def smoothed_pass(passed, rpr_scale):
        Q_scaled = scale_blocks(Q_padded, rpr_scale)
        Xs, Ps = backend.rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, Q_scaled)
        return passed._replace(X=Xs, P=Ps)

    inputs = (Z, R, valid, U, Q)
    return _em_scales(forward, smoothed_pass, inputs, F, options, backend, previous, carried, keep_evidence)


def _em_scales(forward, smoothed_pass, inputs, F, options, backend, previous, carried, keep_evidence):
    """learn_scales over ``forward(apr_scale, rpr_scale, options)`` (a ForwardPass with priors) and
    ``smoothed_pass(passed, rpr_scale)`` (that pass with the smoothed states), for the tangent ``inputs``
    (Z, R, valid, U, Q) and prediction Jacobians F (B, N, 6, 6), with the E-step of ``backend``."""

    def run_smoother(apr_scale, rpr_scale, gated):
        run_options = options.with_changes(apr_scale=apr_scale, rpr_scale=rpr_scale, estimator="ekf")
        if not gated:
            run_options = run_options.with_changes(gate=None, reinit_after=None)
        passed = forward(apr_scale, rpr_scale, run_options)
        smooth = smoothed_pass(passed, rpr_scale)
        C = backend.cross_covariances(passed.X, smooth.X, smooth.P, passed.X_prior, passed.P, passed.P_prior, F)
        return passed, smooth.X, smooth.P, C

    start = np.argmax(inputs[2], axis=1)
    fallback = (options.apr_scale, options.rpr_scale)
    return learn_scales(
        run_smoother, inputs, start, options.threshold, fallback=fallback,
        previous=previous, iterations=options.em_iterations, ratios=backend.residual_ratios,
        likelihood=backend.log_likelihood, carried=carried, keep_evidence=keep_evidence,
    )  # fmt: skip


def learn_noise(predictions: PredictionsBatch, options: FilterOptions | None = None, **changes) -> NoiseScales:
    """Learn the factors on the networks' covariances from the predictions alone (EM on the smoother).

    Parameters
    ----------
    predictions : Predictions or list of Predictions
        A list is one batch: the factors are shared by all its sequences (one network, one scene).
    options, **changes
        As :func:`vkfpos_filter.fusion.sequences.filter_sequence`; the gate is used and the scales are the fallback
        (see :func:`vkfpos_filter.noise.scales.learn_scales`). EM runs on the EKF and the RTS smoother whatever the
        estimator.

    Returns
    -------
    vkfpos_filter.noise.em.NoiseScales
        Factors (translation, rotation) to pass as ``apr_scale`` and ``rpr_scale``.
    """
    options = resolve_options(options, changes)
    batch, _ = as_batch(predictions)
    without = next((p for p in batch if not p.has_rpr), None)
    if without is not None:
        raise InputError(f"{without.source}: no `rpr_pose`: learn_noise fits the APR's and the RPR's factors")
    apr, valid, rpr = vector_inputs(batch, 1.0, 1.0)
    return learned_scales(apr, valid, rpr, options, choose())


def refit_scales(
    apr: Inputs, valid: np.ndarray, rpr: Inputs, options: FilterOptions, backend: Backend, scales: NoiseScales | None
) -> NoiseScales:
    """One refit of the causal adaptive filter on the frames before it (unscaled inputs), from the last fit
    ``scales`` (:func:`incremental`)."""

    def learn(lo, previous, carried):
        n = valid.shape[1]
        return learned_scales(rows(apr, lo, n), valid[:, lo:], rows(rpr, lo, n - 1), options, backend, previous,
                              carried, keep_evidence=True)  # fmt: skip

    return incremental(learn, scales, valid)


def incremental(learn: Callable, scales: NoiseScales | None, valid: np.ndarray) -> NoiseScales:
    """A refit that learns on the new frames only: ``learn(lo, previous, carried)`` fits on frames lo ..
    (:func:`vkfpos_filter.noise.scales.learn_scales`), here from the last fit ``scales`` and its evidence of the
    frames before lo, where that spans ``MIN_EVIDENCE_FRAMES`` frames at least and every sequence has an APR
    among the new frames; on every frame otherwise, or where the new frames' errors look persistent. (A fit
    on 40 frames with gross APR errors and overconfident variances can be far off, an RPR factor of 10^4,
    and frozen statistics would keep it; a refit on every frame corrects it.) Each frame's E-step then runs in
    one refit only, and the refits cost about one fit on the whole sequence in all."""
    previous = scales if scales is not None and scales.identified else None
    evidence = previous.evidence if previous is not None else None
    if (
        evidence is not None
        and evidence.frames >= MIN_EVIDENCE_FRAMES
        and valid[:, evidence.frames :].any(axis=1).all()
    ):
        fit = learn(evidence.frames, previous, evidence)
        if fit.evidence is not None:
            return fit
    return learn(0, previous, None)


def learned_motion(
    Z: np.ndarray, R: np.ndarray, valid: np.ndarray, dt: np.ndarray, options: FilterOptions, backend: Backend
) -> tuple[MotionNoise, np.ndarray]:
    """The constant-velocity prior's noise learned on these frames (MotionNoise) and R (..., 6, 6) with its
    blocks scaled by the learned APR factors."""
    fit = learn_motion_noise(Z, R, valid, dt, options.acceleration, threshold=options.threshold,
                             forward=backend.cv_forward)  # fmt: skip
    return fit, scale_blocks(R, fit.apr)


def adaptive_forward(
    apr: Inputs, valid: np.ndarray, rpr: Inputs, options: FilterOptions, backend: Backend
) -> tuple[ForwardPass, NoiseScales | None]:
    """The causal adaptive filter on unscaled inputs: (ForwardPass, NoiseScales or None).

    Each span of :func:`~vkfpos_filter.fusion.refit_schedule.scheduled_fits` is filtered with the factors of its
    refit, from the first frame on.
    The refits read the inputs only, so they all run first; the filter then runs one pass for each stretch
    of consecutive spans that found the same factors (it is causal: a pass to a later frame agrees with a
    shorter one on the frames they share).
    """

    def learn(c, scales):
        return refit_scales(prefix(apr, c), valid[:, :c], prefix(rpr, c - 1), options, backend, scales)

    scales, schedule = None, []  # (lo, hi, factors, persistent): frames lo .. hi - 1 and how they are filtered
    for lo, hi, scales in scheduled_fits(valid, learn, None):
        factors = (options.apr_scale, options.rpr_scale) if scales is None else (scales.apr, scales.rpr)
        schedule.append((lo, hi, factors, scales is not None and not scales.identified))
    pieces = []
    for stretch in _stretches(schedule):
        (apr_scale, rpr_scale), end = stretch[0][2], stretch[-1][1]
        run_options = options.with_changes(apr_scale=apr_scale, rpr_scale=rpr_scale)
        scaled = rescaled(prefix(apr, end), apr_scale)
        forward = run_forward(
            scaled, valid[:, :end], rescaled(prefix(rpr, end - 1), rpr_scale), run_options, False, backend
        )
        if any(persistent for *_, persistent in stretch):
            allowing = with_persistent_apr(forward, scaled, valid[:, :end], backend)
        for lo, hi, _, persistent in stretch:
            pieces.append([a[:, lo:hi] for a in (allowing if persistent else forward)[:4]])
    X, P, nis, accepted = (np.concatenate(parts, axis=1) for parts in zip(*pieces, strict=True))
    return ForwardPass(X, P, nis, accepted, None, None, np.argmax(valid, axis=1)), scales


def _stretches(schedule: list) -> list[list]:
    """The pieces (lo, hi, factors, persistent) of a schedule in runs of consecutive ones whose factors
    (apr_scale, rpr_scale) scale the networks' variances alike."""

    def per_axis(piece):
        return tuple(tuple(np.broadcast_to(variance_scale(f), 6)) for f in piece[2])

    return [list(run) for _, run in groupby(schedule, key=per_axis)]


def with_persistent_apr(forward: ForwardPass, apr: Inputs, valid: np.ndarray, backend: Backend) -> ForwardPass:
    """The pass with covariances that allow for APR errors persisting unresolved
    (:func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`), for the scaled APR inputs it ran on."""
    R = backend.pose_inputs(*apr)[1]
    return forward._replace(P=persistent_covariance(forward.P, R, valid))


class EKF(FixedNoiseEKF):
    """The SE(3) EKF of :class:`vkfpos_filter.filtering.ekf.FixedNoiseEKF`, with fixed or learned noise.

    Parameters
    ----------
    gate, reinit_after, iterations
        As :class:`vkfpos_filter.filtering.ekf.FixedNoiseEKF`.
    noise : {"fixed", "adaptive"}
        "fixed" takes every Q and R as given (the textbook filter). "adaptive" learns factors on their
        translation and rotation blocks as :func:`vkfpos_filter.fusion.sequences.filter_sequence` does with
        ``noise="adaptive"``: at frames 40, 80, 160, ... it fits them on the frames before, and at their
        take-up frames 45, 90, 180, ... (:class:`~vkfpos_filter.fusion.refit_schedule.CausalRefits`) it
        refilters the frames so far with them and goes on; its estimates then equal that function's on the
        same inputs. A frame
        is a ``predict`` and an ``update`` (``valid`` False or a second ``predict`` where it has no APR); the
        inputs so far are kept. Where a refit leaves the APR's persistence unresolved
        (``scales.identified`` False), ``cov`` stays the filter's own; that function reports it widened
        (:func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`).
    em_iterations : int
        At most this many EM steps a refit (``noise="adaptive"``).

    Attributes
    ----------
    pose, cov
        As :class:`vkfpos_filter.filtering.ekf.FixedNoiseEKF`.
    scales : vkfpos_filter.noise.em.NoiseScales or None
        The factors of the last refit (``noise="adaptive"``; None before the first).
    """

    def __init__(
        self, *, gate: float | None = DEFAULT_GATE, reinit_after: int | None = DEFAULT_REINIT_AFTER,
        iterations: int = 1, noise: str = "fixed", em_iterations: int = DEFAULT_EM_ITERATIONS,
    ) -> None:  # fmt: skip
        super().__init__(gate=gate, reinit_after=reinit_after, iterations=iterations)
        if noise not in ("fixed", "adaptive"):
            raise InputError(f"unknown noise model {noise!r}; choose one of fixed, adaptive")
        check_count(em_iterations, "em_iterations")
        self.noise = noise
        self.em_iterations = int(em_iterations)
        self.scales: NoiseScales | None = None
        self._history: _History | None = None

    def _settings(self) -> str:
        return f"{super()._settings()}, noise={self.noise!r}"

    def initialize(self, Z: ArrayLike, cov: ArrayLike) -> None:
        """Start from a pose (..., 4, 4) with covariance (..., 6, 6); the leading axes set the batch."""
        super().initialize(Z, cov)
        self.scales = None
        self._history = _History(self.pose, self.cov) if self.noise == "adaptive" else None
        self._refits = CausalRefits(self._learn)  # (run with noise="adaptive" only)

    def predict(self, U: ArrayLike, cov: ArrayLike) -> None:
        """Propagate with the relative pose U (..., 4, 4) of covariance cov (..., 6, 6)."""
        if self._history is None:
            return super().predict(U, cov)
        pose = self._require_initialized()
        U, cov = as_pose(U, "U"), as_covariance(cov, "cov")
        U, cov = np.broadcast_to(U, pose.shape), np.broadcast_to(cov, pose.shape[:-2] + (6, 6))
        if self._history.needs_update:  # the frame before had no APR
            no_apr = np.zeros(pose.shape[:-2], bool)
            self._history.add_measurement(pose, np.broadcast_to(np.eye(6), cov.shape), no_apr)
        learned = self._refits.frame(self._history.frames)
        if learned is not None:
            self._take_up(learned)
        self._history.add_motion(U, cov)
        self._predict(U, _se3.adjoint(_se3.inverse(U)), scale_blocks(cov, self._history.factors[1]))

    def update(self, Z: ArrayLike, cov: ArrayLike, valid: ArrayLike | None = None) -> UpdateInfo:
        """Correct with the absolute pose Z (..., 4, 4), covariance cov (..., 6, 6); ``valid`` as
        :meth:`vkfpos_filter.filtering.ekf.FixedNoiseEKF.update`."""
        Z, cov, has = self._measurement(Z, cov, valid)
        if self._history is None:
            return self._update(Z, cov, has)
        if not self._history.needs_update:
            raise InputError("with noise='adaptive' each frame takes one predict, then at most one update")
        self._history.add_measurement(Z, cov, has)
        return self._update(Z, scale_blocks(np.asarray(cov), self._history.factors[0]), has)

    def _options(self):
        return FilterOptions(gate=self.gate, reinit_after=self.reinit_after, iterations=self.iterations,
                             em_iterations=self.em_iterations)  # fmt: skip

    def _learn(self, c):
        """The factors learned on frames 0 .. c - 1, as filter_sequence's causal refits learn them."""
        history, options, backend = self._history, self._options(), choose()

        def learn(lo, previous, carried):
            window = [np.ascontiguousarray(a[:, lo:]) for a in history.arrays(c)]
            return learned_tangent_scales(*window, options, backend, previous, carried, keep_evidence=True)

        return incremental(learn, self.scales, history.arrays(c)[2])

    def _take_up(self, scales):
        """Take up the factors ``scales``: refilter every frame so far with them and take up the state of the
        last."""
        history, batch, backend = self._history, self.pose.shape[:-2], choose()
        self.scales = scales
        history.factors = (self.scales.apr, self.scales.rpr)
        Z, R, valid, U, Q = history.arrays(history.frames)
        passed = backend.tangent_forward(Z, scale_blocks(R, self.scales.apr), valid, U,
                                         scale_blocks(Q, self.scales.rpr), self._options())  # fmt: skip
        self.pose = passed.X[:, -1].reshape(batch + (4, 4))
        self.cov = passed.P[:, -1].reshape(batch + (6, 6))
        self.rejections = rejections_at_end(passed.accepted, valid, self.reinit_after).reshape(batch)


class _History:
    """The inputs an adaptive :class:`EKF` has taken so far, unscaled: one APR row a frame (Z, R, valid) and
    one motion (U, Q) between frames, and its factors (translation, rotation) on R and Q."""

    def __init__(self, Z, R):
        self.Z, self.R, self.valid = [Z.copy()], [R.copy()], [np.ones(Z.shape[:-2], bool)]
        self.U, self.Q = [], []
        self.factors = ((1.0, 1.0), (1.0, 1.0))

    @property
    def frames(self):
        """Frames with their APR row (the first one's: the initial state)."""
        return len(self.Z)

    @property
    def needs_update(self):
        """The last motion's frame has no APR row yet."""
        return len(self.U) == len(self.Z)

    def add_motion(self, U, Q):
        self.U.append(U.copy())
        self.Q.append(Q.copy())

    def add_measurement(self, Z, R, valid):
        self.Z.append(Z.copy())
        self.R.append(R.copy())
        self.valid.append(np.asarray(valid, bool).copy())

    def arrays(self, n):
        """Z, R, valid (B, n, ...) of the first n frames and U, Q (B, n - 1, ...) between them, C-contiguous."""
        B = self.valid[0].size

        def stacked(rows, tail):
            return np.ascontiguousarray(np.stack(rows, axis=-len(tail) - 1).reshape((B, len(rows)) + tail))

        return (stacked(self.Z[:n], (4, 4)), stacked(self.R[:n], (6, 6)), stacked(self.valid[:n], ()),
                stacked(self.U[: n - 1], (4, 4)), stacked(self.Q[: n - 1], (6, 6)))  # fmt: skip
