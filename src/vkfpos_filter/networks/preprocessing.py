"""What goes into a network and what comes out: OpenCV preprocessing of the images, as a model's
:class:`~vkfpos_filter.networks.contract.ModelSpec` says, and the decoding of its outputs into pose vectors and
log-variances (:data:`vkfpos_filter.data.predictions.LOG_VAR_RANGE`)."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..data.predictions import log_var_bounds
from ..errors import ModelError
from .contract import MAX_SIDE, ModelSpec

if TYPE_CHECKING:
    from .._typing import ArrayLike, FloatArray

log = logging.getLogger(__name__)

__all__ = ["preprocess", "decode_outputs", "Decoder", "same_preprocessing"]


def same_preprocessing(a: ModelSpec, b: ModelSpec) -> bool:
    """Whether two image models' specs preprocess alike (resize, crop, pixel mean and std)."""
    keys = ("vkfpos.resize", "vkfpos.crop", "vkfpos.pixel_mean", "vkfpos.pixel_std")
    ma, mb = a.to_metadata(), b.to_metadata()
    return all(ma[k] == mb[k] for k in keys)


def _resize_shape(height, width, resize):
    kind, value = resize
    if kind == "exact":
        return value
    scale = value / min(height, width)
    size = max(1, round(height * scale)), max(1, round(width * scale))
    if max(size) > MAX_SIDE:
        raise ModelError(
            f"resizing a {height}x{width} image to shorter side {value} gives {size[0]}x{size[1]}, "
            f"beyond {MAX_SIDE} pixels a side"
        )
    return size


def preprocess(image: np.ndarray, spec: ModelSpec) -> np.ndarray:
    """One RGB uint8 image (H, W, 3) to the network input (3, h, w) float32, as ``spec`` says.

    Resize (INTER_AREA when shrinking, INTER_LINEAR when enlarging), centre crop,
    scale to [0, 1], normalize by the pixel mean and std, HWC -> CHW.
    """
    height, width = image.shape[:2]
    new_h, new_w = _resize_shape(height, width, spec.resize)
    if (new_h, new_w) != (height, width):
        shrinking = new_h * new_w < height * width
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    if spec.crop is not None:
        crop_h, crop_w = spec.crop
        if crop_h > image.shape[0] or crop_w > image.shape[1]:
            raise ModelError(
                f"crop {crop_h}x{crop_w} is larger than the resized image {image.shape[0]}x{image.shape[1]}"
            )
        top, left = (image.shape[0] - crop_h) // 2, (image.shape[1] - crop_w) // 2
        image = image[top : top + crop_h, left : left + crop_w]
    mean: np.ndarray = np.asarray(spec.pixel_mean, dtype=np.float32)  # an image model's: set
    std: np.ndarray = np.asarray(spec.pixel_std, dtype=np.float32)
    x = (image.astype(np.float32) / 255.0 - mean) / std
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def decode_outputs(pose: ArrayLike, log_var: ArrayLike | None, spec: ModelSpec) -> tuple[FloatArray, FloatArray | None]:
    """Network outputs to pose vectors (t [m], phi [rad]) and the log-variances of that vector.

    Undoes the translation normalization (t = mean + std * t_net, variances times std^2, so a block
    log-variance becomes per-axis when std differs between axes) and converts ``logq`` (u, with
    q = (cos|u|, sin|u| u/|u|)) to the rotation vector phi = 2 u (variances times 4). Log-variances outside
    the accepted range (:data:`vkfpos_filter.data.predictions.LOG_VAR_RANGE`) are clipped into it, with one
    warning per role.

    Returns
    -------
    pose : ndarray of shape (N, 6)
    log_var : ndarray of shape (N, 2) or (N, 6), or None (a pose-only model's, given as None)
    """
    return Decoder(spec)(pose, log_var)


_clipped_roles: set[str] = set()


class Decoder:
    """:func:`decode_outputs` for one spec, its constants computed once (for loops over single frames).

    pose = scale * pose_net + offset and log_var = log_var_net + shift (made per axis first where the
    translation std differs between axes), then clipped into range.
    """

    def __init__(self, spec: ModelSpec) -> None:
        self.role = spec.role
        mean, std = np.asarray(spec.translation_mean, float), np.asarray(spec.translation_std, float)  # set
        rotation = 2.0 if spec.rotation == "logq" else 1.0  # phi = 2 u
        self.scale = np.concatenate([std, np.full(3, rotation)])
        self.offset = np.concatenate([mean, np.zeros(3)])
        shift = np.concatenate([2.0 * np.log(std), np.full(3, 2.0 * np.log(rotation))])
        self.anisotropic = not np.all(np.abs(std - std[0]) <= 1e-8 + 1e-5 * abs(std[0]))  # as np.allclose
        self.shifts = {6: shift, 2: shift[[0, 3]]}  # per axis, per block
        self.bounds = {6: log_var_bounds(6), 2: log_var_bounds(2)}

    def __call__(self, pose: ArrayLike, log_var: ArrayLike | None) -> tuple[FloatArray, FloatArray | None]:
        vector: FloatArray = self.scale * np.asarray(pose) + self.offset  # float64
        if log_var is None:
            return vector, None
        raw = np.asarray(log_var)
        if raw.shape[1] == 2 and self.anisotropic:
            raw = np.repeat(raw, 3, axis=1)
        if raw.shape[1] not in self.shifts:
            raise ModelError(f"the {self.role}'s log_var has {raw.shape[1]} columns, expected 2 or 6")
        shifted: FloatArray = raw + self.shifts[raw.shape[1]]
        low, high = self.bounds[raw.shape[1]]
        outside = (shifted < low) | (shifted > high)
        if not outside.any():
            return vector, shifted
        self._warn_clipped(int(outside.sum()), outside.size)
        return vector, np.clip(shifted, low, high)

    def row(self, pose: np.ndarray, log_var: np.ndarray | None, source: object) -> tuple[FloatArray, FloatArray | None]:
        """``self`` on one row of outputs, pose (6,) and log_var (w,) or None, compiled (a frame-by-frame loop's
        path): pose (6,) and log_var (2 | 6,). A value that is not finite is a ModelError naming ``source``."""
        if log_var is None:
            vector, _ = self(pose[None], None)
            if not np.isfinite(vector).all():
                raise ModelError(f"{source}: output 'pose' is NaN or inf")
            return vector[0], None
        from .._kernels.decoding import decode_row_into

        width = 6 if len(log_var) == 6 or self.anisotropic else 2
        vector, decoded = np.empty(6), np.empty(width)
        low, high = self.bounds[width]
        clipped = decode_row_into(pose, log_var, self.scale, self.offset, self.shifts[width], low, high, vector,
                                  decoded)  # fmt: skip
        if clipped < 0:
            name = "pose" if not np.isfinite(pose).all() else "log_var"
            raise ModelError(f"{source}: output {name!r} is NaN or inf")
        if clipped:
            self._warn_clipped(clipped, width)
        return vector, decoded

    def _warn_clipped(self, count, size):
        if self.role not in _clipped_roles:
            _clipped_roles.add(self.role)
            log.warning(
                "the %s's log-variances leave the accepted range (%d of %d values here): clipped to it; "
                "later clips are not reported", self.role, count, size,
            )  # fmt: skip
