"""Online localization: one frame at a time, as a robot or a phone sees them.

:class:`Localizer` runs the networks on each new image (the encoder once; the previous frame's code is
kept for the RPR) and advances the same filter as :func:`vkfpos_filter.fusion.sequences.filter_sequence`: the
compiled EKF step, or the constant-velocity prior for an APR alone, with the same options and noise
modes. With ``noise="adaptive"`` it learns at the same frames as the offline causal filter, on the frames
seen so far, on a thread, and takes what it learned up at the frame fixed in advance
(:func:`vkfpos_filter.fusion.refit_schedule.take_up_frame`: an eighth of the frames later), so no step waits for
learning unless the thread is still at work then, and the estimates do not depend on when it finishes (it
also filters the frames before again, and each step takes that state one frame on: a take-up is one step).
Given the same network outputs, ``step`` over a sequence gives the offline filter's poses (to 1e-9).

With ``lag=L`` each step also returns the smoothed estimate of the frame L back (``Estimate.lagged``):
the RTS smoother run backwards over the last L + 1 frames only, which is exactly what the smoother over
every frame seen so far gives for that frame (the backward pass from frame k reaches frame k - L
through frames k - L .. k alone), at a cost bounded by L per step. ``finish()`` smooths the whole
sequence as :func:`vkfpos_filter.fusion.sequences.smooth_sequence` does.

A frame whose image is late (timestamp not after the last) is refused; skipped frames need nothing: the
RPR runs on the pair (previous frame seen, new frame) and spans the gap.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .. import _kernels
from ..errors import InputError
from ..fusion import backends
from ..fusion.adaptive import learned_motion, refit_scales
from ..fusion.inputs import apr_inputs, resolve_options, vector_inputs
from ..fusion.refit_schedule import CausalRefits
from ..fusion.sequences import smooth_sequence
from ..lie.gaussian import column_factors
from ..networks.onnx_models import as_models
from .online_arguments import check_lag, rpr_source
from .online_filters import OnlineConstantVelocity, OnlineEKF
from .online_frames import OnlineFrames

if TYPE_CHECKING:
    from .._typing import ArrayLike, PathLike
    from ..data.estimate import Estimate
    from ..data.predictions import Predictions
    from ..data.trajectory import Trajectory
    from ..evaluation.recording import Recorder
    from ..fusion.backends import Backend
    from ..fusion.options import FilterOptions
    from ..networks.onnx_models import Models
    from ..noise.em import NoiseScales

__all__ = [
    "Localizer",
]


class Localizer:
    """Frame-by-frame localization with ONNX models (see the module notes).

    Parameters
    ----------
    models : Models or path
        From :func:`vkfpos_filter.networks.onnx_models.load_models` (shared-encoder or full; an APR alone runs
        the constant-velocity prior), or the folder or file it loads them from.
    options : FilterOptions, optional
        As for :func:`vkfpos_filter.fusion.sequences.filter_sequence`; ``**changes`` change fields of it.
    lag : int
        Also return the smoothed estimate of the frame this many frames back (0: none).
    background_refits : bool
        With ``noise="adaptive"``: learn each refit on a thread while frames go on arriving (the default),
        or in the step at the refit frame (which then waits for it: 40-120 ms where EM has work to do,
        ``benchmarks/online.py``). Either way the factors are taken up at the same later frame, so
        the estimates are the same.
    rpr : {"network", "geometric", "none"}, optional
        Where the relative poses come from: the models' RPR (the default where they have one), the geometry
        of each step's pair (:func:`vkfpos_filter.vision.odometry.pair_motion`: RGB-D where :meth:`step` is
        given the frames' depth, else monocular; a step geometry cannot answer is bridged as offline),
        or none (the constant-velocity prior; the default for an APR alone).
    intrinsics : array_like of shape (3, 3) or vkfpos_filter.vision.camera.Camera, optional
        The camera's K (OpenCV's convention), or K with its lens distortion, for ``rpr="geometric"``.
    recorder : vkfpos_filter.evaluation.recording.Recorder, optional
        Record each step into it (:meth:`~vkfpos_filter.evaluation.recording.Recorder.step`: the image, the
        pose, its ellipsoid, the NIS and the gate's decision; the geometric RPR's tracks).
    """

    def __init__(
        self, models: Models | PathLike, options: FilterOptions | None = None, *, lag: int = 0,
        background_refits: bool = True, rpr: str | None = None, intrinsics: ArrayLike | None = None,
        recorder: Recorder | None = None, **changes,
    ) -> None:  # fmt: skip
        self.models = models = as_models(models)
        self.rpr, self.camera = rpr_source(models, rpr, intrinsics)  # camera: a Camera (K, distortion)
        self.background_refits = bool(background_refits)
        self.recorder = recorder
        self.options = resolve_options(options, changes)
        check_lag(lag)
        self.lag = int(lag)
        if self.options.estimator != "ekf":
            raise InputError("Localizer runs the compiled EKF: estimator='ekf'")
        if self.options.noise == "adaptive":
            import scipy.optimize  # noqa: F401  (the refits' fits: imported now, not at the first refit's frame)
        self.frames = OnlineFrames(models, self.rpr, self.camera, self.options.max_speed)
        self.reset()

    def reset(self) -> None:
        """Forget every frame: the next ``step`` starts a new sequence."""
        self.frames.reset()
        online = OnlineEKF if self.rpr != "none" else OnlineConstantVelocity
        self.filter: OnlineEKF | OnlineConstantVelocity = online(self.frames, self.options, self.lag)
        self._scales = (self.options.apr_scale, self.options.rpr_scale)
        self._noise = None
        self._refits = None
        if self.options.noise == "adaptive":
            job = self._learn_and_refilter if self.rpr != "none" else self.learn
            self._refits = CausalRefits(
                lambda inputs: job(*inputs),
                background=self.background_refits,
                prepare=lambda k: (self.predictions().head(k), self._scales, self._noise),
            )

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def window(self) -> int:
        """Frames of filter state the fixed-lag smoother keeps (``lag + 1``, at least 2): bounded, whatever
        the sequence's length."""
        return self.filter.capacity if isinstance(self.filter, OnlineEKF) else self.lag + 1

    def wait_for_refit(self, timeout: float | None = None) -> None:
        """Block until a background refit under way has finished (it is still taken up at its take-up frame);
        returns at once where none is."""
        if self._refits is not None:
            self._refits.result(timeout)

    def needs_compiling(self) -> bool:
        """Whether the kernels a step or an adaptive refit runs have no compiled copy yet (:meth:`warm_up`
        then compiles them)."""
        from .._kernels.decoding import decode_row_into

        if self.rpr != "none":
            from .._kernels.ekf import ekf_step_into
            from .._kernels.smoother import window_into

            refits = self.options.noise == "adaptive" and _kernels.cold()  # the filter and smoother passes
            return refits or _kernels.cold((ekf_step_into, decode_row_into) + ((window_into,) if self.lag else ()))
        from .._kernels.lie import pose_inputs

        return _kernels.cold((pose_inputs, decode_row_into))

    def warm_up(self, image: np.ndarray, depth: np.ndarray | None = None) -> None:
        """Step ``image`` (RGB uint8, (H, W, 3); with ``depth`` for the geometric RPR) as three frames and, with
        ``noise="adaptive"``, learn on them as a refit does, on the compiled kernels; then forget them
        (:meth:`reset`). The kernels a step and a refit run are compiled or loaded now (see
        :meth:`needs_compiling`), not at the first real frame or at a refit in the middle of a live run."""
        self.reset()
        for t in range(3):
            self.step(image, float(t), depth)
        if self.options.noise == "adaptive":
            self.learn(self.predictions().head(3), self._scales, self._noise, backends.compiled_backend())
        self.reset()

    def step(self, image: np.ndarray, timestamp: float, depth: np.ndarray | None = None) -> Estimate:
        """Localize one RGB uint8 image (H, W, 3) taken at ``timestamp`` (s), with its z-depth (H, W) (m) where
        ``rpr="geometric"`` has one: the frame's :class:`Estimate`."""
        t = float(timestamp)
        times = self.frames.timestamps
        if not math.isfinite(t) or (times and t <= times[-1]):
            raise InputError(f"timestamp {t!r} must be finite and after the previous frame's {times[-1]!r}"
                             if times else f"timestamp {t!r} must be finite")  # fmt: skip
        if self.rpr == "geometric" and depth is not None and np.shape(depth) != np.shape(image)[:2]:
            raise InputError(f"with rpr='geometric' a step's depth must be (H, W) of its image's size, got "
                             f"{np.shape(depth)}")  # fmt: skip
        if not times:  # the first frame compiles the step's kernels where they are not cached: say so, once
            backends.announce(self.needs_compiling)
        self.frames.observe(image, t, depth, self.recorder)
        k = len(self) - 1
        if self._refits is not None:
            if self.rpr != "none" and self._refits.pending is not None:
                self._catch_up(wait=self._refits.due(k))  # waits only if the thread is still at work at the take-up
            learned = self._refits.frame(k)
            if learned is not None:
                self._adopt(learned)
        if isinstance(self.filter, OnlineEKF):
            estimate = self.filter.step(k, self._scales, self._noise)
        else:
            estimate = self.filter.step(k, self._scales[0])
        if self.recorder is not None:
            self.recorder.step(estimate, image, start=times[0], threshold=self.filter.threshold)
        return estimate

    def predictions(self) -> Predictions:
        """The frames seen so far as :class:`~vkfpos_filter.data.predictions.Predictions`."""
        return self.frames.predictions()

    def finish(self) -> Trajectory:
        """The whole sequence so far, smoothed (:func:`~vkfpos_filter.fusion.sequences.smooth_sequence`): a
        Trajectory."""
        return smooth_sequence(self.predictions(), self.options)

    def learn(self, prefix: Predictions, scales: tuple, previous: NoiseScales | None,
              backend: Backend | None = None) -> NoiseScales | tuple:  # fmt: skip
        """What a refit learns on the frames ``prefix`` from the factors ``scales`` (APR's, RPR's) and the last
        fit ``previous``, as the offline causal filter's refit does: NoiseScales with an RPR, or (MotionNoise,
        the APR's factors on top of the options') for the constant-velocity prior. ``backend``: the kernels
        it runs (:mod:`vkfpos_filter.fusion.backends`; the compiled ones by default). A subclass may learn
        otherwise; it runs on the refit thread with ``background_refits``."""
        if self.rpr != "none":
            apr, valid, rpr = vector_inputs([prefix], 1.0, 1.0)
            return refit_scales(apr, valid, rpr, self.options, backend or backends.online(), previous)
        backend = backend or backends.compiled_backend()
        apr, valid = apr_inputs([prefix], self.options.apr_scale)
        dt = np.diff(prefix.timestamps)[None]
        Z, R = backend.pose_inputs(*apr)
        noise, _ = learned_motion(Z, R, valid, dt, self.options, backend)
        return noise, tuple(column_factors(self.options.apr_scale, 2) * np.asarray(noise.apr))

    # adaptive noise: the offline filter's causal refits, taken up at their frames

    def _learn_and_refilter(self, prefix, scales, previous):
        """A refit's work for the EKF, off the step: what it learns on ``prefix`` (frames 0 .. k - 1) and those
        frames filtered again with it: (NoiseScales, state (x, p, rejections) of frame k - 1, k);
        :meth:`_catch_up` takes it through the frames since."""
        learned = self.learn(prefix, scales, previous)
        return learned, self.filter.refiltered(prefix, learned), len(prefix)

    def _catch_up(self, wait):
        """A finished refit's state (or, with ``wait``, the refit's when it finishes) advanced through the
        frames that came since, about one a step, so that its take-up frame has none left to filter."""
        if wait or self._refits.done():
            learned, state, j = self._refits.result()
            state, j = self.filter.advance_to(state, j, len(self) - 1, (learned.apr, learned.rpr))
            self._refits.advance((learned, state, j))

    def _adopt(self, learned):
        """Take up what a refit learned at this frame: the state of the frame before, filtered from the first
        frame with the new factors (the EKF's by its refit and :meth:`_catch_up`; the constant-velocity
        prior's here), as the offline filter has it."""
        if isinstance(self.filter, OnlineEKF):  # (caught up to the frame before)
            scales, (x, p, self.filter.rejections), _ = learned
            self._noise, self._scales, self.filter.state = scales, (scales.apr, scales.rpr), (x, p)
            return
        self.filter.adopt(learned, self.predictions().head(len(self) - 1))
        self._scales = (learned[1], self._scales[1])
