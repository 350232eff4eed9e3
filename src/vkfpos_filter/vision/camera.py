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

__all__ = ["Camera", "read_calibration", "checked_intrinsics", "checked_camera", "check_principal_point",
           "checked_distortion",
           "undistort_pixels", "undistort_depth", "EDGE_SHARE", "DISTORTION_SIZES"]  # fmt: skip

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
    """The first of ``names`` in the file as an array: an ``!!opencv-matrix``, a plain YAML map
    ``{rows, cols, data}`` or a plain sequence of numbers; None where none is there."""
    node = next((storage.getNode(n) for n in names if not storage.getNode(n).empty()), None)
    if node is None:
        return None
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())])
    if not (node.isMap() and node.getNode("dt").empty()):  # an !!opencv-matrix
        return node.mat()
    data, rows, cols = node.getNode("data"), node.getNode("rows"), node.getNode("cols")
    if data.empty() or not data.isSeq():
        return np.array([])
    values = np.array([data.at(i).real() for i in range(data.size())])
    shape = (int(rows.real()), int(cols.real())) if not (rows.empty() or cols.empty()) else (values.size,)
    return values.reshape(shape) if values.size == np.prod(shape) else values


def checked_intrinsics(K: object, where: str) -> np.ndarray:
    """K as a float (3, 3) array, or an InputError naming ``where`` and what is wrong: its shape, "the focal
    length" (positive and finite) or "the principal point" (finite)."""
    try:
        K = np.asarray(K, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: the camera matrix must be 3x3 numbers, got {type(K).__name__}") from None
    if K.shape != (3, 3):
        raise InputError(f"{where}: the camera matrix must be 3x3, got shape {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (np.isfinite([fx, fy]).all() and fx > 0 and fy > 0):
        raise InputError(f"{where}: the focal length must be positive and finite, got fx={fx:g}, fy={fy:g}")
    if not np.isfinite([cx, cy]).all():
        raise InputError(f"{where}: the principal point must be finite, got cx={cx:g}, cy={cy:g}")
    if not np.isfinite(K).all():
        raise InputError(f"{where}: the camera matrix must hold finite numbers, got {K.tolist()}")
    return K


def checked_camera(K: object, image: object, where: str = "K") -> np.ndarray:
    """K checked (:func:`checked_intrinsics`) and its principal point inside ``image`` (an (H, W[, C]) array)."""
    K = checked_intrinsics(K, where)
    shape = np.shape(np.asarray(image))
    if len(shape) >= 2:
        check_principal_point(K, shape[1], shape[0], where)
    return K


def check_principal_point(K: np.ndarray, width: int, height: int, where: str) -> None:
    """An InputError naming ``where`` unless the principal point of K lies inside the width x height image."""
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise InputError(f"{where}: the principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image "
                         "(cx in 0-width, cy in 0-height pixels)")  # fmt: skip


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
    if len(parts) == 4 or (len(parts) > 1 and not Path(value).exists()):
        if len(parts) != 4:
            raise InputError(f"--intrinsics {value!r}: expected four numbers fx,fy,cx,cy, got {len(parts)}")
        try:
            fx, fy, cx, cy = (float(x) for x in parts)
        except ValueError as error:
            raise InputError(f"--intrinsics {value!r}: expected four numbers fx,fy,cx,cy ({error})") from error
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return Camera(checked_intrinsics(K, f"--intrinsics {value!r}"), None)
    path = Path(value)
    if not path.exists():
        raise InputError(f"--intrinsics {value!r}: no such calibration file (or give fx,fy,cx,cy)")
    if not path.is_file():
        raise InputError(f"--intrinsics {value!r}: a folder, not a calibration file")
    matrix, coefficients = _read_storage(path)
    if matrix is None or np.shape(matrix) != (3, 3):
        raise InputError(f"{value}: no 3x3 camera_matrix (or K) in the calibration file")
    K = checked_intrinsics(matrix, value)
    distortion = None if coefficients is None else checked_distortion(coefficients, value)
    return Camera(K, distortion)


def _read_storage(path):
    """The camera matrix and distortion coefficients of an OpenCV calibration file (arrays or None), or an
    InputError naming it where OpenCV cannot parse it (OpenCV's own log kept back)."""
    from .._opencv_log import errors_only

    try:
        with errors_only(silent=True):
            storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
            opened = storage.isOpened()
            found = (_node(storage, MATRIX_NAMES), _node(storage, DISTORTION_NAMES)) if opened else None
            storage.release()
    except SystemError:  # OpenCV's parser failed inside its constructor: an empty or foreign file
        raise InputError(f"{path}: not a calibration file OpenCV can parse (empty, or not YAML or XML)") from None
    except (cv2.error, ValueError) as error:
        reason = str(error).strip().splitlines()[-1]
        raise InputError(f"{path}: not a calibration file OpenCV can parse (YAML or XML with camera_matrix; "
                         f"{reason})") from None  # fmt: skip
    if found is None:
        raise InputError(f"{path}: not a calibration file OpenCV can parse (YAML or XML with camera_matrix)")
    return found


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
