"""The filters a :class:`~vkfpos_filter.localization.localizer.Localizer` steps, one frame at a time.

- :class:`OnlineEKF`: the compiled EKF step of :mod:`vkfpos_filter._kernels.ekf` (the RPR as the motion),
  its state kept in a mirrored ring of ``lag + 1`` frames (at least 2) for the fixed-lag smoother
  (:func:`vkfpos_filter._kernels.smoother.window_into`: the RTS recursions over the ring's frames, which
  give for frame k - lag exactly what the smoother over every frame so far gives);
- :class:`OnlineConstantVelocity`: the constant-velocity prior of
  :func:`vkfpos_filter.filtering.constant_velocity.cv_step` for an APR alone, its window smoothed by
  :func:`vkfpos_filter.filtering.constant_velocity.cv_window_smoothed`.

Both report a frame's covariance as the offline filter does, and take up what a refit learned as the
offline causal filter has it (:mod:`vkfpos_filter.fusion.refit_schedule`).
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from ..data.estimate import Estimate
from ..filtering.constant_velocity import cv_step, cv_window_smoothed
from ..filtering.forward import after_update, rejections_at_end
from ..fusion import backends
from ..fusion.inputs import apr_inputs, rescaled, vector_inputs
from ..fusion.passes import run_forward
from ..lie.gaussian import scale_blocks

if TYPE_CHECKING:
    from ..data.predictions import Predictions
    from ..fusion.options import FilterOptions
    from ..noise.em import NoiseScales
    from .online_frames import OnlineFrames

__all__ = ["OnlineEKF", "OnlineConstantVelocity"]


class OnlineEKF:
    """The compiled EKF step over :class:`~vkfpos_filter.localization.online_frames.OnlineFrames`, with the
    fixed-lag smoother's ring (``lag``: frames back; 0 for none)."""

    def __init__(self, frames: OnlineFrames, options: FilterOptions, lag: int) -> None:
        from .._kernels.ekf import step_scratch

        self.frames, self.options, self.lag = frames, options, lag
        self.threshold = options.threshold
        self.capacity = C = max(lag + 1, 2)  # frames kept, each twice (a mirrored ring)
        shapes = {"X": 4, "P": 6, "X_prior": 4, "P_prior": 6, "F": 6, "Q": 6, "X_prior_inv": 4, "G": 6}
        self._ring = {name: np.zeros((2 * C, n, n)) for name, n in shapes.items()}
        names = ("X", "P", "X_prior", "P_prior", "F", "Q")
        self._slots = [tuple(self._ring[name][j] for name in names) for j in range(C)]  # the step's outputs
        self._smoothed = np.empty((lag + 1, 4, 4)), np.empty((lag + 1, 6, 6))
        self._scratch = step_scratch()
        self.state: tuple | None = None  # (x, p) of the last frame
        self.rejections = 0

    def step(self, k: int, scales: tuple, noise: NoiseScales | None) -> Estimate:
        """Frame k's estimate (with the smoothed one of frame k - lag), with the factors ``scales`` (APR's,
        RPR's) and the last fit ``noise``."""
        x, p = self._slots[k % self.capacity][:2]
        state = (*self.state, self.rejections) if k and self.state is not None else None
        ok, nis, self.rejections = self.advance(state, k, scales, self._slots[k % self.capacity], self._scratch)
        self.state = (x, p)
        t = self.frames.timestamps[k]
        estimate = Estimate(k, t, x.copy(), self.reported(p, k, scales[0], noise), bool(ok), float(nis))
        return estimate if self.lag == 0 else self._with_smoothed(estimate, k, scales[0], noise)

    def advance(self, state: tuple | None, k: int, scales: tuple, outputs: tuple, scratch: tuple) -> tuple:
        """Frame k's compiled EKF step from ``state`` (x, p, rejections) of frame k - 1 (None: the first frame)
        with the factors ``scales``, into ``outputs`` (x, p, x_prior, p_prior, F, Q): (ok, nis, rejections)."""
        from .._kernels.ekf import ekf_start_into, ekf_step_into

        x, p, x_prior, p_prior, F, Q = outputs
        apr = (self.frames.rows["apr_pose"][k], *self.frames.log_var("apr", k, scales[0]))  # pose, log-var, factors
        if state is None:
            ekf_start_into(*apr, x, p, scratch[2], scratch[3])
            return True, np.nan, 0
        x_prev, p_prev, rejections = state
        ok, nis = ekf_step_into(x_prev, p_prev, *self.frames.motion(k - 1, scales[1]), *apr, self.threshold,
                                self.options.iterations, x, p, x_prior, p_prior, F, Q, *scratch)  # fmt: skip
        rejections, reset = after_update(rejections, True, ok, self.options.reinit_after)
        if reset:
            ekf_start_into(*apr, x, p, scratch[2], scratch[3])
            F[:] = 0.0  # the smoother's chain breaks at a restart (forward.without_restarted_motions)
        return ok, nis, rejections

    def advance_to(self, state: tuple, k: int, end: int, scales: tuple) -> tuple[tuple, int]:
        """``state`` of frame k - 1 stepped through frames k .. end - 1 with the factors ``scales``, on buffers
        of its own (the step's ring is left as it is): (the state of frame end - 1, end)."""
        from .._kernels.ekf import step_scratch

        outputs, scratch = tuple(np.zeros((n, n)) for n in (4, 6, 4, 6, 6, 6)), step_scratch()
        for j in range(k, end):
            _, _, rejections = self.advance(state, j, scales, outputs, scratch)
            state = (outputs[0].copy(), outputs[1].copy(), rejections)
        return state, max(end, k)

    def refiltered(self, prefix: Predictions, learned: NoiseScales) -> tuple:
        """The state (x, p, rejections) of the last frame of ``prefix``, filtered again from its first frame
        with the factors ``learned`` (one compiled pass)."""
        apr, valid, rpr = vector_inputs([prefix], 1.0, 1.0)
        run = self.options.with_changes(apr_scale=learned.apr, rpr_scale=learned.rpr)
        forward = run_forward(rescaled(apr, learned.apr), valid, rescaled(rpr, learned.rpr), run, False,
                              backends.online())  # fmt: skip
        rejections = int(rejections_at_end(forward.accepted, valid, self.options.reinit_after)[0])
        return np.ascontiguousarray(forward.X[0, -1]), np.ascontiguousarray(forward.P[0, -1]), rejections

    def reported(self, cov: np.ndarray, k: int, apr_scale: float | tuple, noise: NoiseScales | None) -> np.ndarray:
        """A copy of the covariance of frame k's estimate as the offline filter reports it: allowing for APR
        errors that persist unresolved where the last refit found them, ``P_k + R_k``
        (:func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`; here every frame has an APR)."""
        if noise is None or noise.identified:
            return cov.copy()
        from .._kernels.lie import pose_inputs

        pose = np.asarray(self.frames.rows["apr_pose"][k], float)[None, None]
        _, R = pose_inputs(pose, self.frames.variances("apr", k, apr_scale)[None, None])
        return cov + R[0, 0]

    def _with_smoothed(self, estimate, k, apr_scale, noise):
        """The estimate with the smoothed one of frame k - lag: the RTS recursions over the ring's last
        lag + 1 frames (each frame's gain and inverse prior are computed once, when it arrives)."""
        from .._kernels.smoother import window_into

        ring, (Xs, Ps) = self._ring, self._smoothed
        window_into(ring["X"], ring["P"], ring["X_prior"], ring["P_prior"], ring["F"], ring["Q"],
                    ring["X_prior_inv"], ring["G"], k, self.lag, Xs, Ps)  # fmt: skip
        if k < self.lag:
            return estimate
        i = k - self.lag
        lagged = Estimate(i, self.frames.timestamps[i], Xs[0].copy(), self.reported(Ps[0], i, apr_scale, noise),
                          estimate.accepted, np.nan)  # fmt: skip
        return estimate._replace(lagged=lagged)


class OnlineConstantVelocity:
    """The constant-velocity prior over an APR alone (``lag``: frames back smoothed; 0 for none)."""

    def __init__(self, frames: OnlineFrames, options: FilterOptions, lag: int) -> None:
        self.frames, self.options, self.lag = frames, options, lag
        self.threshold = options.threshold
        self.acceleration = tuple(options.acceleration)
        self._window: deque[tuple] = deque(maxlen=lag + 1)
        self.state: tuple | None = None
        self.rejections = 0

    def step(self, k: int, apr_scale: float | tuple) -> Estimate:
        """Frame k's estimate (with the smoothed one of frame k - lag), the APR's variances scaled by
        ``apr_scale``."""
        from .._kernels.lie import pose_inputs

        f = self.frames.rows
        Z, R = pose_inputs(np.asarray(f["apr_pose"][k], float)[None, None],
                           self.frames.variances("apr", k, apr_scale)[None, None])  # fmt: skip
        dt = f["timestamps"][k] - f["timestamps"][k - 1] if k else 0.0
        self.state, row, nis, ok, self.rejections = cv_step(
            self.state, Z[:, 0], R[:, 0], dt, self.acceleration, self.threshold, self.options.reinit_after,
            self.rejections,
        )  # fmt: skip
        self._window.append(row)
        x, cov = self.state[0][0], self.state[2][0]
        estimate = Estimate(k, f["timestamps"][k], x.copy(), cov[:6, :6].copy(), ok, nis)
        if self.lag == 0 or k < self.lag:
            return estimate
        i = k - self.lag
        Xs, Ps = cv_window_smoothed(list(self._window))
        return estimate._replace(lagged=Estimate(i, f["timestamps"][i], Xs, Ps, ok, np.nan))

    def adopt(self, learned: tuple, frames_before: Predictions) -> None:
        """Take up what a refit learned, (MotionNoise, the APR's factors), at this frame: the state of the
        frame before, filtered from the first frame with the learned acceleration and factors, as the offline
        filter has it (the acceleration applies to every frame)."""
        backend = backends.compiled_backend()
        noise, _ = learned
        apr, valid = apr_inputs([frames_before], self.options.apr_scale)
        Z, R = backend.pose_inputs(*apr)
        self.acceleration = noise.acceleration
        run = {"threshold": self.threshold, "reinit_after": self.options.reinit_after}
        forward = backend.cv_forward(Z, scale_blocks(R, noise.apr), valid, np.diff(frames_before.timestamps)[None],
                                     noise.acceleration, **run)  # fmt: skip
        self.state = (forward.X[:, -1], forward.v[:, -1], forward.P[:, -1])
        self.rejections = int(rejections_at_end(forward.accepted, valid, self.options.reinit_after)[0])
