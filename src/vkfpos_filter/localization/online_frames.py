"""The frames a :class:`~vkfpos_filter.localization.localizer.Localizer` has seen: the networks (or the
geometry) run on each new image, and their outputs kept as the rows of a predictions file.

:class:`OnlineFrames` runs the encoder once a frame (the previous frame's code is kept for the RPR), the
APR and RPR heads, or the geometric RPR of :class:`vkfpos_filter.vision.odometry.FrameOdometry`, and hands
the filter each frame's inputs as the offline filter takes them from a predictions file: the log-variances
(:data:`vkfpos_filter.data.predictions.PRIOR_LOG_VAR` for a model without), the factors on their
variances, and a step without a geometric motion bridged as
:func:`vkfpos_filter.fusion.bridging.bridged_motion` bridges it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np

from .._images import checked_rgb
from ..data.motion_prior import DEFAULT_MAX_SPEED
from ..data.predictions import PRIOR_LOG_VAR, Predictions
from ..errors import InputError
from ..fusion.bridging import bridged_motion
from ..lie.gaussian import column_factors, scaled_variances
from ..networks.preprocessing import Decoder, preprocess, same_preprocessing
from ..vision.odometry import FrameOdometry, file_terms

if TYPE_CHECKING:
    from ..evaluation.recording import Recorder
    from ..networks.onnx_models import Models, OnnxModel
    from ..vision.camera import Camera

__all__ = ["OnlineFrames"]

#: The per-frame rows kept (the predictions file's arrays).
ROWS = ("timestamps", "apr_pose", "apr_log_var", "rpr_pose", "rpr_log_var", "rpr_valid", "rpr_cov")


class OnlineFrames:
    """The networks' outputs frame by frame, as the rows of :class:`~vkfpos_filter.data.predictions.Predictions`.

    Parameters
    ----------
    models : Models
        The networks (shared-encoder or full).
    rpr : {"network", "geometric", "none"}
        Where the relative poses come from.
    camera : Camera or None
        The camera of the geometric RPR.
    max_speed : float
        The geometric RPR's bound (m/s): a faster motion is a missing step.
    """

    def __init__(self, models: Models, rpr: str, camera: Camera | None, max_speed: float = DEFAULT_MAX_SPEED) -> None:
        self.models, self.rpr, self.camera, self.max_speed = models, rpr, camera, max_speed
        self._encoder = models.encoder if models.shared else None  # the models a step runs, and their decoders
        self._apr = cast("OnnxModel", models.apr_head if models.shared else models.apr)  # a set has an APR
        self._rpr = (models.rpr_head if models.shared else models.rpr) if rpr == "network" else None
        self._decode_apr = Decoder(models.apr_spec)
        shared, full = ("feature", "feature_prev", "feature_curr"), ("image", "image_prev", "image_curr")
        self._inputs = shared if models.shared else full  # the APR's input, the RPR's two
        self._decode_rpr = Decoder(models.rpr_spec) if models.has_rpr else None  # (with self._rpr)
        self._own_rpr = (
            models.rpr is not None and not models.shared and not same_preprocessing(models.image_spec, models.rpr.spec)
        )
        self._factors: dict[tuple, tuple] = {}
        self._prior = {network: np.asarray(PRIOR_LOG_VAR[network], float) for network in ("apr", "rpr")}
        self.reset()

    def reset(self) -> None:
        """Forget every frame."""
        self.rows: dict[str, list] = {key: [] for key in ROWS}
        self._previous_code: np.ndarray | None = None
        self._first_shape: tuple | None = None  # (H, W) of the first frame
        self._odometry = (  # rpr="geometric"
            FrameOdometry(self.camera, max_speed=self.max_speed) if self.camera is not None else None
        )

    def __len__(self) -> int:
        return len(self.rows["timestamps"])

    @property
    def timestamps(self) -> list[float]:
        """The frames' timestamps (s)."""
        return self.rows["timestamps"]

    def observe(self, image: np.ndarray, t: float, depth: np.ndarray | None, recorder: Recorder | None) -> None:
        """Run the networks (or the geometry) on frame ``image`` (RGB uint8; grey and RGBA converted, see
        :func:`vkfpos_filter._images.checked_rgb`) taken at ``t`` and keep their outputs. A frame that fails
        (bad input, or a network or the geometry raising) leaves the frames as they were before it."""
        image = checked_rgb(image)
        first = self._first_shape if len(self) else None
        if self.rpr == "geometric" and first and image.shape[:2] != first:
            raise InputError(f"`image` is {image.shape[1]}x{image.shape[0]}, but the frames before are "
                             f"{first[1]}x{first[0]}: the geometric RPR tracks frames of one size")  # fmt: skip
        lengths = {key: len(rows) for key, rows in self.rows.items()}
        code, odometry = self._previous_code, self._odometry.snapshot() if self._odometry is not None else None
        try:
            self._observe(image, t, depth, recorder)
        except BaseException:
            for key, n in lengths.items():
                del self.rows[key][n:]
            self._previous_code = code
            if self._odometry is not None and odometry is not None:
                self._odometry.restore(odometry)
            raise
        self._first_shape = self._first_shape or image.shape[:2]

    def _observe(self, image, t, depth, recorder):
        x = preprocess(image, self.models.image_spec)[None]
        code = self._encoder.run_checked({"image": x})[0] if self._encoder is not None else x
        apr = self._apr.run_checked({self._inputs[0]: code}, finite=False)  # the decoder checks
        pose, log_var = self._decode_apr.row(apr[0][0], apr[1][0] if len(apr) > 1 else None, self._apr.path)
        f = self.rows
        f["timestamps"].append(t)
        f["apr_pose"].append(pose)
        f["apr_log_var"].append(log_var)
        if self._rpr is not None:
            rpr_code = preprocess(image, self._rpr.spec)[None] if self._own_rpr else code
            if self._previous_code is not None:
                feed = {self._inputs[1]: self._previous_code, self._inputs[2]: rpr_code}
                rpr = self._rpr.run_checked(feed, finite=False)
                decode = cast(Decoder, self._decode_rpr)
                rpose, rlog = decode.row(rpr[0][0], rpr[1][0] if len(rpr) > 1 else None, self._rpr.path)
                f["rpr_pose"].append(rpose)
                f["rpr_log_var"].append(rlog)
            self._previous_code = rpr_code
        elif self._odometry is not None:
            motion = self._odometry.step(image, depth, t - f["timestamps"][-2] if len(f["timestamps"]) > 1 else 0.0)
            if motion is not None:
                if recorder is not None:
                    recorder.tracks(len(self) - 1, t - f["timestamps"][0], motion.tracks, image.shape[1])
                terms = file_terms(motion) if motion.valid else (np.zeros(6), np.zeros(6), np.zeros((6, 6)))
                for key, value in zip(("rpr_pose", "rpr_log_var", "rpr_cov"), terms, strict=True):
                    f[key].append(value)
                f["rpr_valid"].append(motion.valid)

    def predictions(self) -> Predictions:
        """The frames seen so far as :class:`~vkfpos_filter.data.predictions.Predictions`."""
        f, n = self.rows, len(self)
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

    def log_var(self, network: str, k: int, scale: float | tuple) -> tuple[np.ndarray, np.ndarray]:
        """Frame k's APR or step k's RPR log-variances (PRIOR_LOG_VAR for a model without) and the per-column
        factors of ``scale`` on their variances, as :func:`vkfpos_filter.fusion.inputs.vector_inputs` applies
        them."""
        log_var = self.rows[f"{network}_log_var"][k]
        if log_var is None:
            log_var = self._prior[network]
        key = (network, scale if np.isscalar(scale) else tuple(np.ravel(scale)))  # (a refit thread asks with its own)
        if key not in self._factors:  # writeable arrays: one kernel type
            self._factors[key] = (np.array(column_factors(scale, 2)), np.array(column_factors(scale, 6)))
        per_block, per_axis = self._factors[key]
        return log_var, (per_block if len(log_var) == 2 else per_axis)

    def motion(self, j: int, scale: float | tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step j's RPR as the compiled step takes it: (pose (6,), log-variances, factors ``scale`` on their
        variances); a step without one bridged as :func:`vkfpos_filter.fusion.bridging.bridged_motion` bridges
        it."""
        f = self.rows
        if self.rpr != "geometric" or f["rpr_valid"][j]:
            return (f["rpr_pose"][j], *self.log_var("rpr", j, scale))
        poses = np.array(f["rpr_pose"][: j + 1])
        variances = np.exp(np.array(f["rpr_log_var"][: j + 1]))  # the networks' (per axis), as offline
        pose, var = bridged_motion(poses, variances, np.array(f["rpr_valid"][: j + 1]))
        return pose[j], np.log(var[j]), self.log_var("rpr", j, scale)[1]

    def variances(self, network: str, k: int, scale: float | tuple) -> np.ndarray:
        """Scaled variances of frame k's APR or step k's RPR (exp, then the per-column factors)."""
        log_var = self.rows[f"{network}_log_var"][k]
        return scaled_variances(self._prior[network] if log_var is None else log_var, scale)
