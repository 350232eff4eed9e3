"""The camera of the geometric RPR: its calibration read from the command line or a file, and its lens
distortion taken out of tracked pixels and depth images.

A :class:`Camera` is the pinhole ``K`` in OpenCV's convention (pixel centres at whole coordinates)
with OpenCV's distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]])``
of the images, or None
where the images are undistorted. The geometric RPR works in the undistorted pinhole: tracked pixels
are undistorted as points (``cv2.undistortPoints`` with ``P = K``: each pixel where an ideal pinhole with
the same ``K`` would see it), and a depth image, registered to its distorted colour image, is resampled
onto the undistorted pixel grid (``cv2.initUndistortRectifyMap``) in inverse depth, bilinearly and only
inside blocks of agreeing depths, so that no depth is made up across an edge.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ..errors import InputError

__all__ = ["Camera", "read_calibration", "checked_distortion", "undistort_pixels", "undistort_depth",
           "EDGE_SHARE", "DISTORTION_SIZES"]  # fmt: skip

#: A depth edge: the inverse depths of a 2 x 2 block spread by more than this share of their value.
EDGE_SHARE = 0.02
#: How many distortion coefficients OpenCV takes.
DISTORTION_SIZES = (4, 5, 8, 12, 14)
#: The calibration file's names for the camera matrix and the distortion coefficients.
MATRIX_NAMES, DISTORTION_NAMES = ("camera_matrix", "K"), ("distortion_coefficients", "D", "dist_coeffs")


class Camera(NamedTuple):
    """A camera: K (3, 3) and its distortion coefficients (n,), or None for undistorted images."""

    K: np.ndarray
    distortion: np.ndarray | None = None


def _node(storage, names):
    node = next((storage.getNode(n) for n in names if not storage.getNode(n).empty()), None)
    return None if node is None else node.mat()


def checked_distortion(coefficients: object, where: str) -> np.ndarray | None:
    """Distortion coefficients as a float array (n,), None where they are all zero.

    Raises
    ------
    InputError
        Naming ``where``, unless they are 4, 5, 8, 12 or 14 finite numbers (OpenCV's).
    """
    try:
        distortion = np.asarray(coefficients, dtype=float).ravel()
    except (TypeError, ValueError):
        distortion = np.array([np.nan])
    if distortion.size not in DISTORTION_SIZES or not np.isfinite(distortion).all():
        raise InputError(f"{where}: the distortion coefficients must be 4, 5, 8, 12 or 14 finite numbers "
                         f"(OpenCV's k1, k2, p1, p2[, k3[, ...]]), got {np.asarray(coefficients).ravel()}")  # fmt: skip
    return distortion if np.any(distortion != 0) else None


def read_calibration(value: str) -> Camera:
    """The camera from ``fx,fy,cx,cy`` (undistorted images) or an OpenCV calibration file (YAML or XML with
    ``camera_matrix`` or ``K``, and ``distortion_coefficients``, ``D`` or ``dist_coeffs`` where the images
    are distorted: :func:`checked_distortion`).

    Raises
    ------
    InputError
        Naming the value or the file and what was expected.
    """
    parts = value.split(",")
    distortion = None
    if len(parts) == 4:
        try:
            fx, fy, cx, cy = (float(x) for x in parts)
        except ValueError as error:
            raise InputError(f"--intrinsics {value!r}: expected four numbers fx,fy,cx,cy ({error})") from error
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    else:
        storage = cv2.FileStorage(value, cv2.FILE_STORAGE_READ) if Path(value).is_file() else None
        if storage is None or not storage.isOpened():
            raise InputError(f"--intrinsics {value!r}: expected fx,fy,cx,cy or an OpenCV calibration file")
        matrix, coefficients = _node(storage, MATRIX_NAMES), _node(storage, DISTORTION_NAMES)
        storage.release()
        if matrix is None or np.shape(matrix) != (3, 3):
            raise InputError(f"{value}: no 3x3 camera_matrix (or K) in the calibration file")
        K = np.asarray(matrix, dtype=float)
        distortion = None if coefficients is None else checked_distortion(coefficients, value)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"--intrinsics {value!r}: the focal lengths must be positive and finite")
    return Camera(K, distortion)


def undistort_pixels(pixels: np.ndarray, K: np.ndarray, distortion: np.ndarray | None) -> np.ndarray:
    """Pixels (n, 2) of the distorted image where the undistorted pinhole K sees them (unchanged without
    distortion)."""
    if distortion is None or len(pixels) == 0:
        return pixels
    points = cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), K, distortion, P=K)
    return points.reshape(-1, 2)


def undistort_depth(depth: np.ndarray, K: np.ndarray, distortion: np.ndarray | None) -> np.ndarray:
    """A depth image (H, W) of the distorted image resampled onto the undistorted pinhole K's pixels: its
    inverse depth interpolated bilinearly where the four depths around agree within :data:`EDGE_SHARE`, 0
    elsewhere (at depth edges, unknown depth, outside the image), so that no depth is made up across an edge
    (unchanged without distortion)."""
    if distortion is None:
        return depth
    h, w = np.shape(depth)
    z = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0)
    inverse = np.where(z > 0, 1.0 / np.maximum(z, 1e-6), 0.0).astype(np.float32)
    kernel = np.ones((2, 2), np.uint8)
    near, far = cv2.dilate(inverse, kernel, anchor=(0, 0)), cv2.erode(inverse, kernel, anchor=(0, 0))  # each 2 x 2
    trusted = ((far > 0) & (near - far <= EDGE_SHARE * far)).astype(np.float32)
    map_x, map_y = cv2.initUndistortRectifyMap(K, distortion, None, K, (w, h), cv2.CV_32FC1)
    w_u = cv2.remap(inverse, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    corner_x, corner_y = np.floor(map_x), np.floor(map_y)  # the 2 x 2 block each pixel reads
    block = cv2.remap(trusted, corner_x, corner_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return np.where((block > 0) & (w_u > 0), 1.0 / np.maximum(w_u, 1e-12), 0.0).astype(np.float32)
