"""Corners of one frame tracked into the next, and the motion of a pair: what both geometric RPRs share
(:mod:`vkfpos_filter.vision.odometry` with depth, :mod:`vkfpos_filter.vision.monocular` without).

Shi-Tomasi corners of frame i (``cv2.goodFeaturesToTrack``), tracked into frame j by pyramidal
Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) and kept where the backward track returns within
:data:`MAX_TRACK_ERROR` pixels.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from ..errors import InputError

__all__ = [
    "PairMotion", "missing_motion", "gray", "track_corners", "MAX_TRACK_ERROR", "MAX_CORNERS", "LK_WINDOW",
    "TRACKS_COVARIANCE_INFLATION",
]  # fmt: skip

#: A track is kept where the backward track returns within this many pixels.
MAX_TRACK_ERROR = 0.5
#: Corners looked for in a frame, their least quality (relative) and spacing (pixels).
MAX_CORNERS, CORNER_QUALITY, CORNER_SPACING = 400, 0.01, 3
#: Factor on a Gauss-Newton covariance from the tracks alone: their errors lean alike across the image
#: (pixel locking, aliased textures), which the residuals do not show (chosen for the RGB-D tracks on the demo
#: room's selection trajectories, seeds 100-109).
TRACKS_COVARIANCE_INFLATION = 10.0
#: Lucas-Kanade: window (pixels) and pyramid levels.
LK_WINDOW, LK_LEVELS = 15, 2
_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


class PairMotion(NamedTuple):
    """The motion of one pair of frames.

    Attributes
    ----------
    pose : ndarray of shape (6,)
        Pose vector (t [m], phi [rad]) of ``T_i^-1 T_{i+1}`` (NaN where not valid).
    cov : ndarray of shape (6, 6)
        Its covariance in the pose-vector chart (NaN where not valid).
    valid : bool
    inliers : int
        The tracks the motion rests on (PnP's or the rotation's inliers).
    tracks : ndarray of shape (n, 2, 2)
        Those tracks: pixel (x, y) in frame i, then in frame i + 1 (of the undistorted pinhole where the
        images' distortion was given).
    reason : str
        Why the motion is not valid ("" where it is).
    model : str
        What gave it: "rgbd" (PnP and depth), "rotation" (one camera, the tracks' rotation alone),
        "windowed" (that rotation with its bias, measured over a window, taken out) or "essential" (one
        camera, the essential matrix); "" where not valid.
    """

    pose: np.ndarray
    cov: np.ndarray
    valid: bool
    inliers: int
    tracks: np.ndarray
    reason: str = ""
    model: str = ""


def missing_motion(reason: str, inliers: int = 0) -> PairMotion:
    """The :class:`PairMotion` of a pair geometry cannot answer: NaN, saying why."""
    nothing = np.full(6, np.nan)
    return PairMotion(nothing, np.full((6, 6), np.nan), False, inliers, np.zeros((0, 2, 2)), reason)


def gray(image: np.ndarray, name: str = "image") -> np.ndarray:
    """An RGB (H, W, 3), RGBA (H, W, 4) or grey (H, W) uint8 image as grey (H, W) (the same array where it is
    grey); anything else, a float image among them, is an InputError naming ``name``."""
    try:
        image = np.asarray(image)
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be an RGB uint8 array (H, W, 3), got {type(image).__name__}") from None
    if image.dtype != np.uint8:
        raise InputError(f"`{name}` must be RGB or grey uint8, got dtype {image.dtype}: convert it to 0-255 uint8")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2 and min(image.shape) > 0:
        return image
    if image.ndim == 3 and image.shape[2] in (3, 4) and min(image.shape[:2]) > 0:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY if image.shape[2] == 3 else cv2.COLOR_RGBA2GRAY)
    raise InputError(f"`{name}` must be RGB uint8 (H, W, 3) (grey (H, W) and RGBA (H, W, 4) are converted), got "
                     f"shape {image.shape}")  # fmt: skip


def grey_pair(image_i: np.ndarray, image_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both images of a pair as grey (:func:`gray`), or an InputError where they differ in size."""
    gray_i, gray_j = gray(image_i, "image_i"), gray(image_j, "image_j")
    if gray_i.shape != gray_j.shape:
        (h_i, w_i), (h_j, w_j) = gray_i.shape, gray_j.shape
        raise InputError(f"`image_j` is {w_j}x{h_j} and `image_i` {w_i}x{h_i}: a pair's two frames must be of one size")
    return gray_i, gray_j


def track_corners(gray_i: np.ndarray, gray_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners of frame i and where they are in frame j, (n, 2) pixels each, checked forward and backward."""
    corners = cv2.goodFeaturesToTrack(gray_i, MAX_CORNERS, CORNER_QUALITY, CORNER_SPACING, blockSize=3)
    if corners is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    window = (LK_WINDOW, LK_WINDOW)
    ahead, found, _ = cv2.calcOpticalFlowPyrLK(
        gray_i, gray_j, corners, None, winSize=window, maxLevel=LK_LEVELS, criteria=_LK_CRITERIA
    )
    back, returned, _ = cv2.calcOpticalFlowPyrLK(
        gray_j, gray_i, ahead, None, winSize=window, maxLevel=LK_LEVELS, criteria=_LK_CRITERIA
    )
    error = np.linalg.norm((back - corners)[:, 0], axis=1)
    kept = (found[:, 0] == 1) & (returned[:, 0] == 1) & (error < MAX_TRACK_ERROR)
    return corners[kept, 0].astype(np.float64), ahead[kept, 0].astype(np.float64)
