"""Online localization: one frame at a time, as a robot or a phone sees them.

:class:`Localizer` runs the networks on each new image (the encoder once; the previous frame's code is
kept for the RPR) and advances the same filter as :func:`vkfpos_filter.fusion.sequences.filter_sequence`: the
compiled EKF step, or the constant-velocity prior for an APR alone, with the same options and noise
modes. With ``noise="adaptive"`` it learns at the same frames as the offline causal filter, on the frames
seen so far, on a thread, and takes what it learned up at the frame fixed in advance
(:func:`vkfpos_filter.fusion.adaptive.take_up_frame`: an eighth of the frames later), so no step waits for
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
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from .. import _kernels
from ..data.estimate import Estimate
from ..data.predictions import PRIOR_LOG_VAR, Predictions
from ..errors import InputError
from ..filtering.constant_velocity import cv_step, cv_window_smoothed
from ..filtering.forward import after_update, rejections_at_end
from ..fusion import backends
from ..fusion.adaptive import learned_motion, refit_frames, refit_scales, take_up_frame
from ..fusion.inputs import apr_inputs, bridged_motion, rescaled, resolve_options, run_forward, vector_inputs
from ..fusion.sequences import smooth_sequence
from ..lie.gaussian import column_factors, scale_blocks
from ..networks.onnx_models import as_models
from ..networks.preprocessing import Decoder, preprocess, same_preprocessing
from ..vision.odometry import FrameOdometry, file_terms
from .online_arguments import check_lag, rpr_source

if TYPE_CHECKING:
    from .._typing import ArrayLike, PathLike
    from ..data.trajectory import Trajectory
    from ..evaluation.recording import Recorder
    from ..fusion.options import FilterOptions
    from ..networks.onnx_models import Models

__all__ = [
    "Localizer",
]


class Localizer:
    """Frame-by-frame localization with ONNX models (see the module notes).

    Parameters
    ----------
    models : Models or path
        From :func:`vkfpos_filter.networks.onnx_models.load_models` (shared-encoder or full; an APR alone runs the
        constant-velocity prior), or the folder or file it loads them from.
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
        of each step's pair (:func:`vkfpos_filter.vision.odometry.pair_motion`: RGB-D where :meth:`step` is given
        the frames' depth, else monocular; a step geometry cannot answer is bridged as offline),
        or none (the constant-velocity prior; the default for an APR alone).
    intrinsics : array_like of shape (3, 3) or vkfpos_filter.vision.camera.Camera, optional
        The camera's K (OpenCV's convention), or K with its lens distortion, for ``rpr="geometric"``.
    recorder : vkfpos_filter.evaluation.recording.Recorder, optional
        Record each step into it (:meth:`~vkfpos_filter.evaluation.recording.Recorder.step`: the image, the pose, its
        ellipsoid, the NIS and the gate's decision; the geometric RPR's tracks).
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
        self._worker = None  # the refit thread (a ThreadPoolExecutor), made at the first background refit
        self.options = resolve_options(options, changes)
        check_lag(lag)
        self.lag = int(lag)
        self._threshold = self.options.threshold  # the gate's NIS bound (a chi-square quantile: computed once)
        if self.options.estimator != "ekf":
            raise InputError("Localizer runs the compiled EKF: estimator='ekf'")
        if self.options.noise == "adaptive":
            import scipy.optimize  # noqa: F401  (the refits' fits: imported now, not at the first refit's frame)
        self._encoder = models.encoder if models.shared else None  # the models a step runs, and their decoders
        self._apr = models.apr_head if models.shared else models.apr
        self._rpr = (models.rpr_head if models.shared else models.rpr) if self.rpr == "network" else None
        self._decode_apr = Decoder(models.apr_spec)
        shared, full = ("feature", "feature_prev", "feature_curr"), ("image", "image_prev", "image_curr")
        self._inputs = shared if models.shared else full  # the APR's input, the RPR's two
        self._decode_rpr = Decoder(models.rpr_spec) if models.has_rpr else None
        self._own_rpr = (
            models.rpr is not None and not models.shared and not same_preprocessing(models.image_spec, models.rpr.spec)
        )
        self.reset()

    def reset(self) -> None:
        """Forget every frame: the next ``step`` starts a new sequence."""
        self._frames: dict[str, list] = {key: [] for key in ("timestamps", "apr_pose", "apr_log_var", "rpr_pose",
                                                              "rpr_log_var", "rpr_valid", "rpr_cov")}  # fmt: skip
        self._previous_code = None
        self._odometry = FrameOdometry(self.camera) if self.camera is not None else None  # rpr="geometric"
        self._state = None
        self._window: deque[tuple] = deque(maxlen=self.lag + 1)  # the constant-velocity prior's
        if self.rpr != "none":
            from .._kernels.ekf import step_scratch

            self._capacity = C = max(self.lag + 1, 2)  # frames kept, each twice (a mirrored ring)
            shapes = {"X": 4, "P": 6, "X_prior": 4, "P_prior": 6, "F": 6, "Q": 6, "X_prior_inv": 4, "G": 6}
            self._ring = {name: np.zeros((2 * C, n, n)) for name, n in shapes.items()}
            names = ("X", "P", "X_prior", "P_prior", "F", "Q")
            self._slots = [tuple(self._ring[name][j] for name in names) for j in range(C)]  # the step's outputs
            self._smoothed = np.empty((self.lag + 1, 4, 4)), np.empty((self.lag + 1, 6, 6))
            self._scratch = step_scratch()
        self._rejections = 0
        self._scales = (self.options.apr_scale, self.options.rpr_scale)
        self._noise = None
        self._acceleration = tuple(self.options.acceleration)
        self._refits = refit_frames(2**62)
        self._pending = None  # (take-up frame, a background refit's Future or what an in-step refit learned)
        self._factors: dict[str, tuple] = {}
        self._prior = {network: np.asarray(PRIOR_LOG_VAR[network], float) for network in ("apr", "rpr")}

    def __len__(self) -> int:
        return len(self._frames["timestamps"])

    @property
    def window(self) -> int:
        """Frames of filter state the fixed-lag smoother keeps (``lag + 1``, at least 2): bounded, whatever
        the sequence's length."""
        return self._capacity if self.rpr != "none" else self.lag + 1

    def wait_for_refit(self, timeout: float | None = None) -> None:
        """Block until a background refit under way has finished (it is still taken up at its take-up frame);
        returns at once where none is."""
        if self._pending is not None and hasattr(self._pending[1], "result"):
            self._pending[1].result(timeout)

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
            self._learn(self.predictions().head(3), self._scales, self._noise, backends.compiled_backend())
        self.reset()

    def step(self, image: np.ndarray, timestamp: float, depth: np.ndarray | None = None) -> Estimate:
        """Localize one RGB uint8 image (H, W, 3) taken at ``timestamp`` (s), with its z-depth (H, W) (m) where
        ``rpr="geometric"`` has one: the frame's :class:`Estimate`."""
        t = float(timestamp)
        times = self._frames["timestamps"]
        if not math.isfinite(t) or (times and t <= times[-1]):
            raise InputError(f"timestamp {t!r} must be finite and after the previous frame's {times[-1]!r}"
                             if times else f"timestamp {t!r} must be finite")  # fmt: skip
        if self.rpr == "geometric" and depth is not None and np.shape(depth) != np.shape(image)[:2]:
            raise InputError(f"with rpr='geometric' a step's depth must be (H, W) of its image's size, got "
                             f"{np.shape(depth)}")  # fmt: skip
        self._observe(image, t, depth)
        k = len(self) - 1
        if self._pending is not None and self.rpr != "none":
            self._catch_up(wait=self._pending[0] == k)  # waits only if the thread is still at work at the take-up
        if self._pending is not None and self._pending[0] == k:
            learned = self._pending[1].result() if hasattr(self._pending[1], "result") else self._pending[1]
            self._pending = None
            self._adopt(learned)
        if k in self._refits[:1] and self.options.noise == "adaptive":
            self._refit(k)
        estimate = self._ekf_step(k) if self.rpr != "none" else self._cv_step(k)
        if self.recorder is not None:
            self.recorder.step(estimate, image, start=times[0], threshold=self._threshold)
        return estimate

    def predictions(self) -> Predictions:
        """The frames seen so far as :class:`~vkfpos_filter.data.predictions.Predictions`."""
        f, n = self._frames, len(self)
        if n == 0:
            raise InputError("no frames yet")
        rpr = f["rpr_pose"] if self.rpr != "none" else None
        geometric = self.rpr == "geometric" and n > 1
        return Predictions(
            rpr_valid=np.array(f["rpr_valid"]) if geometric else None,
            rpr_cov=np.array(f["rpr_cov"]) if geometric else None,
            timestamps=np.array(f["timestamps"]),
            apr_pose=np.array(f["apr_pose"]),
            apr_log_var=None if f["apr_log_var"][0] is None else np.array(f["apr_log_var"]),
            rpr_pose=None if rpr is None else np.array(rpr).reshape(n - 1, 6),
            rpr_log_var=None if rpr is None or n < 2 or f["rpr_log_var"][0] is None else np.array(f["rpr_log_var"]),
            source="Localizer",
        )

    def finish(self) -> Trajectory:
        """The whole sequence so far, smoothed (:func:`~vkfpos_filter.fusion.sequences.smooth_sequence`): a
        Trajectory."""
        return smooth_sequence(self.predictions(), self.options)

    # the networks

    def _observe(self, image, t, depth):
        x = preprocess(image, self.models.image_spec)[None]
        code = self._encoder.run_checked({"image": x})[0] if self._encoder is not None else x
        apr = self._apr.run_checked({self._inputs[0]: code}, finite=False)  # the decoder checks
        pose, log_var = self._decode_apr.row(apr[0][0], apr[1][0] if len(apr) > 1 else None, self._apr.path)
        f = self._frames
        f["timestamps"].append(t)
        f["apr_pose"].append(pose)
        f["apr_log_var"].append(log_var)
        if self._rpr is not None:
            rpr_code = preprocess(image, self._rpr.spec)[None] if self._own_rpr else code
            if self._previous_code is not None:
                feed = {self._inputs[1]: self._previous_code, self._inputs[2]: rpr_code}
                rpr = self._rpr.run_checked(feed, finite=False)
                rpose, rlog = self._decode_rpr.row(rpr[0][0], rpr[1][0] if len(rpr) > 1 else None, self._rpr.path)
                f["rpr_pose"].append(rpose)
                f["rpr_log_var"].append(rlog)
            self._previous_code = rpr_code
        elif self._odometry is not None:
            motion = self._odometry.step(image, depth, t - f["timestamps"][-2] if len(f["timestamps"]) > 1 else 0.0)
            if motion is not None:
                if self.recorder is not None:
                    self.recorder.tracks(len(self) - 1, t - f["timestamps"][0], motion.tracks, image.shape[1])
                terms = file_terms(motion) if motion.valid else (np.zeros(6), np.zeros(6), np.zeros((6, 6)))
                for key, value in zip(("rpr_pose", "rpr_log_var", "rpr_cov"), terms, strict=True):
                    f[key].append(value)
                f["rpr_valid"].append(motion.valid)

    def _log_var(self, network, k, scale):
        """Frame k's APR or step k's RPR log-variances (PRIOR_LOG_VAR for a model without) and the per-column
        factors of ``scale`` on their variances, as :func:`vkfpos_filter.fusion.inputs.vector_inputs` applies them."""
        log_var = self._frames[f"{network}_log_var"][k]
        if log_var is None:
            log_var = self._prior[network]
        key = (network, scale if np.isscalar(scale) else tuple(scale))  # (a refit thread asks with its own)
        if key not in self._factors:  # writeable arrays: one kernel type
            self._factors[key] = (np.array(column_factors(scale, 2)), np.array(column_factors(scale, 6)))
        per_block, per_axis = self._factors[key]
        return log_var, (per_block if len(log_var) == 2 else per_axis)

    def _motion(self, j, scale):
        """Step j's RPR as the compiled step takes it: (pose (6,), log-variances, factors ``scale`` on their
        variances); a step without one bridged as :func:`vkfpos_filter.fusion.inputs.bridged_motion` bridges it."""
        f = self._frames
        if self.rpr != "geometric" or f["rpr_valid"][j]:
            return (f["rpr_pose"][j], *self._log_var("rpr", j, scale))
        poses = np.array(f["rpr_pose"][: j + 1])
        variances = np.exp(np.array(f["rpr_log_var"][: j + 1]))  # the networks' (per axis), as offline
        pose, var = bridged_motion(poses, variances, np.array(f["rpr_valid"][: j + 1]))
        return pose[j], np.log(var[j]), self._log_var("rpr", j, scale)[1]

    def _variances(self, network, k, scale):
        """Scaled variances of frame k's APR or step k's RPR (exp, then the per-column factors)."""
        log_var, factor = self._log_var(network, k, scale)
        return np.exp(log_var) * factor

    # the EKF with an RPR

    def _ekf_step(self, k):
        x, p = self._slots[k % self._capacity][:2]
        state = (*self._state, self._rejections) if k else None
        ok, nis, self._rejections = self._advance(state, k, self._scales, self._slots[k % self._capacity],
                                                  self._scratch)  # fmt: skip
        self._state = (x, p)
        estimate = Estimate(k, self._frames["timestamps"][k], x.copy(), self._reported(p, k), bool(ok), float(nis))
        if self.lag == 0:
            return estimate
        return self._with_smoothed(estimate, k)

    def _advance(self, state, k, scales, outputs, scratch):
        """Frame k's compiled EKF step from ``state`` (x, p, rejections) of frame k - 1 (None: the first frame)
        with the factors ``scales``, into ``outputs`` (x, p, x_prior, p_prior, F, Q): (ok, nis, rejections)."""
        from .._kernels.ekf import ekf_start_into, ekf_step_into

        x, p, x_prior, p_prior, F, Q = outputs
        apr = (self._frames["apr_pose"][k], *self._log_var("apr", k, scales[0]))  # pose, log-variances, factors
        if state is None:
            ekf_start_into(*apr, x, p, scratch[2], scratch[3])
            return True, np.nan, 0
        x_prev, p_prev, rejections = state
        ok, nis = ekf_step_into(x_prev, p_prev, *self._motion(k - 1, scales[1]), *apr, self._threshold,
                                self.options.iterations, x, p, x_prior, p_prior, F, Q, *scratch)  # fmt: skip
        rejections, reset = after_update(rejections, True, ok, self.options.reinit_after)
        if reset:
            ekf_start_into(*apr, x, p, scratch[2], scratch[3])
            F[:] = 0.0  # the smoother's chain breaks at a restart (forward.without_restarted_motions)
        return ok, nis, rejections

    def _reported(self, cov, k):
        """A copy of the covariance of frame k's estimate as the offline filter reports it: allowing for APR
        errors that persist unresolved where the last refit found them, ``P_k + R_k``
        (:func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`; here every frame has an APR)."""
        if self._noise is None or self._noise.identified:
            return cov.copy()
        from .._kernels.lie import pose_inputs

        pose = np.asarray(self._frames["apr_pose"][k], float)[None, None]
        _, R = pose_inputs(pose, self._variances("apr", k, self._scales[0])[None, None])
        return cov + R[0, 0]

    def _with_smoothed(self, estimate, k):
        """The estimate with the smoothed one of frame k - lag: the RTS recursions over the ring's last
        lag + 1 frames (each frame's gain and inverse prior are computed once, when it arrives)."""
        from .._kernels.smoother import window_into

        ring, (Xs, Ps) = self._ring, self._smoothed
        window_into(ring["X"], ring["P"], ring["X_prior"], ring["P_prior"], ring["F"], ring["Q"],
                    ring["X_prior_inv"], ring["G"], k, self.lag, Xs, Ps)  # fmt: skip
        if k < self.lag:
            return estimate
        i = k - self.lag
        lagged = Estimate(i, self._frames["timestamps"][i], Xs[0].copy(), self._reported(Ps[0], i), estimate.accepted,
                          np.nan)  # fmt: skip
        return estimate._replace(lagged=lagged)

    # the constant-velocity prior for an APR alone

    def _cv_step(self, k):
        from .._kernels.lie import pose_inputs

        f = self._frames
        Z, R = pose_inputs(np.asarray(f["apr_pose"][k], float)[None, None],
                           self._variances("apr", k, self._scales[0])[None, None])  # fmt: skip
        dt = f["timestamps"][k] - f["timestamps"][k - 1] if k else 0.0
        self._state, row, nis, ok, self._rejections = cv_step(
            self._state, Z[:, 0], R[:, 0], dt, self._acceleration, self._threshold, self.options.reinit_after,
            self._rejections,
        )  # fmt: skip
        self._window.append(row)
        x, cov = self._state[0][0], self._state[2][0]
        estimate = Estimate(k, f["timestamps"][k], x.copy(), cov[:6, :6].copy(), ok, nis)
        if self.lag == 0 or k < self.lag:
            return estimate
        i = k - self.lag
        Xs, Ps = cv_window_smoothed(list(self._window))
        return estimate._replace(lagged=Estimate(i, f["timestamps"][i], Xs, Ps, ok, np.nan))

    # adaptive noise: the offline filter's causal refits

    def _refit(self, k):
        """At refit frame k: learn on frames 0 .. k - 1 as the offline causal filter does (on a thread with
        ``background_refits``; here otherwise), to be taken up by :meth:`_adopt` at its take-up frame."""
        self._refits.pop(0)
        inputs = (self.predictions().head(k), self._scales, self._noise)
        job = self._learn_and_refilter if self.rpr != "none" else self._learn
        if not self.background_refits:
            self._pending = (take_up_frame(k), job(*inputs))
            return
        self._worker = self._worker or ThreadPoolExecutor(max_workers=1, thread_name_prefix="vkfpos-refit")
        self._pending = (take_up_frame(k), self._worker.submit(job, *inputs))

    def _learn_and_refilter(self, prefix, scales, previous):
        """A refit's work for the EKF, off the step: what it learns on ``prefix`` (frames 0 .. k - 1) and those
        frames filtered again with it (one compiled pass): (NoiseScales, state (x, p, rejections) of frame
        k - 1, k); :meth:`_catch_up` takes it through the frames since."""
        learned = self._learn(prefix, scales, previous)
        apr, valid, rpr = vector_inputs([prefix], 1.0, 1.0)
        run = self.options.with_changes(apr_scale=learned.apr, rpr_scale=learned.rpr)
        forward = run_forward(rescaled(apr, learned.apr), valid, rescaled(rpr, learned.rpr), run, False,
                              backends.online())  # fmt: skip
        rejections = int(rejections_at_end(forward.accepted, valid, self.options.reinit_after)[0])
        state = (np.ascontiguousarray(forward.X[0, -1]), np.ascontiguousarray(forward.P[0, -1]), rejections)
        return learned, state, len(prefix)

    def _catch_up(self, wait):
        """A finished refit's state (or, with ``wait``, the refit's when it finishes) advanced through the
        frames that came since, about one a step, so that its take-up frame has none left to filter."""
        take_up, job = self._pending
        if wait or not hasattr(job, "done") or job.done():
            learned, state, j = job.result() if hasattr(job, "done") else job
            state, j = self._advance_to(state, j, len(self) - 1, (learned.apr, learned.rpr))
            self._pending = (take_up, (learned, state, j))

    def _advance_to(self, state, k, end, scales):
        """``state`` of frame k - 1 stepped through frames k .. end - 1 with the factors ``scales``, on buffers
        of its own (the step's ring is left as it is): (the state of frame end - 1, end)."""
        from .._kernels.ekf import step_scratch

        outputs, scratch = tuple(np.zeros((n, n)) for n in (4, 6, 4, 6, 6, 6)), step_scratch()
        for j in range(k, end):
            _, _, rejections = self._advance(state, j, scales, outputs, scratch)
            state = (outputs[0].copy(), outputs[1].copy(), rejections)
        return state, max(end, k)

    def _learn(self, prefix, scales, previous, backend=None):
        """What a refit learns on ``prefix`` from the factors ``scales`` and the fit ``previous``: NoiseScales
        (with an RPR) or (MotionNoise, the APR's factors on top of the options')."""
        if self.rpr != "none":
            apr, valid, rpr = vector_inputs([prefix], 1.0, 1.0)
            return refit_scales(apr, valid, rpr, self.options, backend or backends.online(), previous)
        backend = backend or backends.compiled_backend()
        apr, valid = apr_inputs([prefix], self.options.apr_scale)
        dt = np.diff(prefix.timestamps)[None]
        noise, _ = learned_motion(*backend.pose_inputs(*apr), valid, dt, self.options, backend)
        return noise, tuple(column_factors(self.options.apr_scale, 2) * np.asarray(noise.apr))

    def _adopt(self, learned):
        """Take up what a refit learned at this frame: the state of the frame before, filtered from the first
        frame with the new factors (the EKF's by its refit and :meth:`_catch_up`; the constant-velocity
        prior's, whose learned acceleration applies to every frame, here), as the offline filter has it."""
        if self.rpr != "none":  # (caught up to the frame before)
            scales, (x, p, self._rejections), _ = learned
            self._noise, self._scales, self._state = scales, (scales.apr, scales.rpr), (x, p)
            return
        p = self.predictions().head(len(self) - 1)
        backend = backends.compiled_backend()
        noise, apr_factors = learned
        apr, valid = apr_inputs([p], self.options.apr_scale)
        Z, R = backend.pose_inputs(*apr)
        self._acceleration = noise.acceleration
        self._scales = (apr_factors, self._scales[1])
        run = {"threshold": self._threshold, "reinit_after": self.options.reinit_after}
        forward = backend.cv_forward(Z, scale_blocks(R, noise.apr), valid, np.diff(p.timestamps)[None],
                                     noise.acceleration, **run)  # fmt: skip
        self._state = (forward.X[:, -1], forward.v[:, -1], forward.P[:, -1])
        self._rejections = int(rejections_at_end(forward.accepted, valid, self.options.reinit_after)[0])
