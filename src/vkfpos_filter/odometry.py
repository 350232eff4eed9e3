"""Relative poses from two-view geometry (OpenCV): an RPR that sees the motion, with the RPR's contract.

For frames i and i + 1 of an RGB-D sequence, :func:`rgbd_motion` gives the motion ``U = T_i^-1 T_{i+1}``
as a pose vector (t [m], phi [rad]) with its covariance in the pose-vector chart, or says that geometry
cannot answer (too few corners, tracks or inliers; no depth); :func:`geometric_rpr` does it for a whole
sequence, in the predictions file's terms (``rpr_pose``, per-axis ``rpr_log_var``, ``rpr_valid``).

The steps: Shi-Tomasi corners of frame i, tracked into frame i + 1 by pyramidal Lucas-Kanade and kept
where the backward track returns within :data:`MAX_TRACK_ERROR` pixels; their depth read from frame i's
depth image (bilinear, and only where the four depths around a corner agree: no depth edge); the points
``X_k = z_k b_k`` (``b_k = K^-1 (u_k, v_k, 1)``) matched to their pixels ``u'_k`` in frame i + 1 by PnP with
RANSAC, then a Levenberg-Marquardt refinement on the inliers (``cv2.solvePnPRansac``, ``solvePnPRefineLM``).

Covariance. PnP finds ``U^-1`` (frame i's points in frame i + 1's coordinates:
``Y_k = U^-1 X_k = R^T (X_k - t)``). The residual of inlier k is ``r_k = pi(Y_k) - u'_k`` with the pinhole
``pi``. Perturbing ``U`` on the right, ``U Exp(delta)``, ``delta = (rho, theta)``, gives
``Y_k -> Exp(-delta) Y_k = Y_k - rho + [Y_k]x theta`` to first order, so::

    J_k = P_k [-I, [Y_k]x]                                 P_k = d pi / d Y (2 x 3) at Y_k
    g_k = d r_k / d z_k = P_k R^T b_k                      the depth's effect on the residual
    S_k = s^2 I_2 + sigma_z(z_k)^2 g_k g_k^T               sigma_z(z) = c z^2 (Kinect-like depth noise)
    C   = (sum_k J_k^T S_k^-1 J_k)^-1                      Gauss-Newton: the covariance of delta

The pixel noise s^2 is the residual scale, estimated on the inliers so that
``sum_k r_k^T S_k^-1 r_k = 2 n - 6`` (fixed-point iterations from their mean square, at least
:data:`MIN_PIXEL_STD` squared). That covariance takes the tracks' errors as independent; they are not:
on the small motions between consecutive frames Lucas-Kanade's errors lean alike across the image
(pixel locking, aliased textures), and what the residuals show is only their independent part. ``C``
is therefore multiplied by :data:`COVARIANCE_INFLATION`, chosen so that the mean NEES of the motions is 6
on selection trajectories of the demo room (seeds 100-109, which no result reports;
``benchmarks/odometry.py`` measures it on fresh ones). ``C`` is then carried into the pose-vector chart
(:func:`vkfpos_filter.gaussian.pose_vector_covariance_from_tangent`); the predictions file and the filter
take its per-axis diagonal.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import cv2
import numpy as np

from . import _se3, _so3, se3
from .errors import InputError
from .gaussian import pose_vector_covariance_from_tangent
from .predictions import log_var_bounds

if TYPE_CHECKING:
    from collections.abc import Callable

    from .datasets import Sequence
    from .predictions import Predictions

__all__ = [
    "PairMotion", "rgbd_motion", "geometric_rpr", "with_geometric_rpr", "read_intrinsics", "DEFAULT_DEPTH_NOISE",
    "MIN_INLIERS", "MAX_TRACK_ERROR", "MIN_PIXEL_STD", "COVARIANCE_INFLATION",
]  # fmt: skip

#: sigma_z = c z^2 (m) of the depth: a Kinect's is about 1.4e-3 z^2 (Khoshelham & Elberink 2012).
DEFAULT_DEPTH_NOISE = 1.5e-3
#: Fewest PnP inliers (and corners, and tracks) a motion needs.
MIN_INLIERS = 15
#: Least share of the depth-backed tracks that PnP must keep as inliers.
MIN_INLIER_SHARE = 0.3
#: A track is kept where the backward track returns within this many pixels.
MAX_TRACK_ERROR = 0.5
#: RANSAC's reprojection threshold (pixels).
RANSAC_THRESHOLD = 1.0
#: The least pixel noise the covariance assumes (pixels).
MIN_PIXEL_STD = 0.05
#: Factor on the Gauss-Newton covariance for the tracks' correlated errors (module notes).
COVARIANCE_INFLATION = 10.0
#: Corners looked for in a frame, their least quality (relative) and spacing (pixels).
MAX_CORNERS, CORNER_QUALITY, CORNER_SPACING = 400, 0.01, 3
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
        PnP inliers.
    tracks : ndarray of shape (n, 2, 2)
        The inlier tracks: pixel (x, y) in frame i, then in frame i + 1.
    reason : str
        Why the motion is not valid ("" where it is).
    """

    pose: np.ndarray
    cov: np.ndarray
    valid: bool
    inliers: int
    tracks: np.ndarray
    reason: str = ""


def _missing(reason, inliers=0):
    nothing = np.full(6, np.nan)
    return PairMotion(nothing, np.full((6, 6), np.nan), False, inliers, np.zeros((0, 2, 2)), reason)


def _gray(image):
    image = np.asarray(image)
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _tracks(gray_i, gray_j):
    """Corners of frame i and where they are in frame j, (n, 2) each, checked forward and backward."""
    corners = cv2.goodFeaturesToTrack(gray_i, MAX_CORNERS, CORNER_QUALITY, CORNER_SPACING, blockSize=3)
    if corners is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    lk = {"winSize": (LK_WINDOW, LK_WINDOW), "maxLevel": LK_LEVELS, "criteria": _LK_CRITERIA}
    ahead, found, _ = cv2.calcOpticalFlowPyrLK(gray_i, gray_j, corners, None, **lk)
    back, returned, _ = cv2.calcOpticalFlowPyrLK(gray_j, gray_i, ahead, None, **lk)
    error = np.linalg.norm((back - corners)[:, 0], axis=1)
    kept = (found[:, 0] == 1) & (returned[:, 0] == 1) & (error < MAX_TRACK_ERROR)
    return corners[kept, 0].astype(np.float64), ahead[kept, 0].astype(np.float64)


def _depth_at(depth, pixels):
    """Bilinear depth (n,) at sub-pixel positions and where it can be trusted: the four depths around are
    valid (> 0, finite) and agree within 2 % (no depth edge between them)."""
    h, w = depth.shape
    x = np.clip(pixels[:, 0], 0.0, w - 1.001)
    y = np.clip(pixels[:, 1], 0.0, h - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    corners = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]]).astype(float)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    near, far = np.nanmin(corners, axis=0), np.nanmax(corners, axis=0)
    good = np.isfinite(corners).all(axis=0) & (near > 0) & (far - near < 0.02 * near)
    return np.where(good, np.sum(corners * weights, axis=0), np.nan), good


def _projection_jacobian(Y, K):
    """d pi / d Y (n, 2, 3) of the pinhole at camera points Y (n, 3)."""
    fx, fy = K[0, 0], K[1, 1]
    x, y, z = Y.T
    P = np.zeros((len(Y), 2, 3))
    P[:, 0, 0], P[:, 0, 2] = fx / z, -fx * x / z**2
    P[:, 1, 1], P[:, 1, 2] = fy / z, -fy * y / z**2
    return P


def _tangent_covariance(X, b, z, pixels, U, K, depth_noise):
    """The Gauss-Newton covariance (6, 6) of the right perturbation of U (module notes)."""
    R, t = U[:3, :3], U[:3, 3]
    Y = (X - t) @ R  # R^T (X - t), row by row
    P = _projection_jacobian(Y, K)
    projected = (Y[:, :2] / Y[:, 2:]) * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]
    r = projected - pixels  # r_k = pi(Y_k) - u'_k
    J = np.concatenate((-P, P @ _so3.hat(Y)), axis=2)  # J_k = P_k [-I, [Y_k]x]
    g = np.einsum("kij,kj->ki", P, b @ R)  # g_k = P_k R^T b_k
    depth_var = (depth_noise * z**2) ** 2  # sigma_z(z)^2
    s2 = max(float(np.mean(r**2)), MIN_PIXEL_STD**2)
    for _ in range(5):  # s^2 such that sum r^T S^-1 r = 2n - 6
        S = s2 * np.eye(2) + depth_var[:, None, None] * g[:, :, None] * g[:, None, :]
        chi2 = float(np.einsum("ki,ki->", r, np.linalg.solve(S, r[..., None])[..., 0]))
        s2 = max(s2 * chi2 / max(2 * len(r) - 6, 1), MIN_PIXEL_STD**2)
    S = s2 * np.eye(2) + depth_var[:, None, None] * g[:, :, None] * g[:, None, :]
    information = np.einsum("kai,kab,kbj->ij", J, np.linalg.inv(S), J)  # sum J^T S^-1 J
    return COVARIANCE_INFLATION * np.linalg.inv(information)


def read_intrinsics(value: str) -> np.ndarray:
    """K (3, 3) from ``fx,fy,cx,cy`` or an OpenCV calibration file (YAML or XML with ``camera_matrix`` or
    ``K``). Distortion coefficients other than zero are refused: the geometric RPR takes undistorted images.

    Raises
    ------
    InputError
        Naming the value or the file and what was expected.
    """
    parts = value.split(",")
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
        node = next((storage.getNode(n) for n in ("camera_matrix", "K") if not storage.getNode(n).empty()), None)
        matrix = None if node is None else node.mat()
        distortion = next((storage.getNode(n).mat() for n in ("distortion_coefficients", "D", "dist_coeffs")
                           if not storage.getNode(n).empty()), None)  # fmt: skip
        storage.release()
        if matrix is None or np.shape(matrix) != (3, 3):
            raise InputError(f"{value}: no 3x3 camera_matrix (or K) in the calibration file")
        if distortion is not None and np.any(np.asarray(distortion) != 0):
            raise InputError(f"{value}: distortion coefficients other than zero; the geometric RPR takes "
                             "undistorted images (undistort them first, e.g. cv2.undistort)")  # fmt: skip
        K = np.asarray(matrix, dtype=float)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"--intrinsics {value!r}: the focal lengths must be positive and finite")
    return K


def rgbd_motion(
    image_i: np.ndarray, depth_i: np.ndarray, image_j: np.ndarray, K: np.ndarray, *,
    depth_noise: float = DEFAULT_DEPTH_NOISE,
) -> PairMotion:  # fmt: skip
    """The motion ``T_i^-1 T_j`` of a camera from frame i (with depth) to frame j (module notes).

    Parameters
    ----------
    image_i, image_j : ndarray of shape (H, W, 3) or (H, W)
        RGB (or grey) uint8 images.
    depth_i : ndarray of shape (H, W)
        Frame i's z-depth (m), registered to its image; 0 or NaN where unknown.
    K : ndarray of shape (3, 3)
        Pinhole intrinsics, OpenCV's convention (pixel centres at whole coordinates); undistorted images.
    depth_noise : float
        c of the depth's sigma_z = c z^2 (m).

    Returns
    -------
    PairMotion
    """
    gray_i, gray_j = _gray(image_i), _gray(image_j)
    depth_i = np.asarray(depth_i, dtype=np.float64)
    if depth_i.shape != gray_i.shape:
        raise InputError(f"the depth image is {depth_i.shape[1]}x{depth_i.shape[0]}, its colour image "
                         f"{gray_i.shape[1]}x{gray_i.shape[0]}: they must be registered, of one size")  # fmt: skip
    u_i, u_j = _tracks(gray_i, gray_j)
    if len(u_i) < MIN_INLIERS:
        return _missing(f"{len(u_i)} tracked corners (a textureless view?)")
    z, good = _depth_at(depth_i, u_i)
    if good.sum() < MIN_INLIERS:
        return _missing(f"{int(good.sum())} tracked corners with depth")
    u_i, u_j, z = u_i[good], u_j[good], z[good]
    b = np.column_stack((u_i, np.ones(len(u_i)))) @ np.linalg.inv(K).T  # b_k = K^-1 (u, v, 1)
    X = b * z[:, None]
    found, rvec, tvec, inliers = cv2.solvePnPRansac(
        X, u_j, K, None, iterationsCount=100, reprojectionError=RANSAC_THRESHOLD, flags=cv2.SOLVEPNP_ITERATIVE
    )
    count = 0 if inliers is None else len(inliers)
    if not found or count < max(MIN_INLIERS, MIN_INLIER_SHARE * len(X)):
        return _missing(f"{count} PnP inliers of {len(X)} tracks", count)
    keep = inliers[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(X[keep], u_j[keep], K, None, rvec, tvec)
    U_inv = np.eye(4)
    U_inv[:3, :3], U_inv[:3, 3] = cv2.Rodrigues(rvec)[0], tvec[:, 0]
    U = _se3.inverse(U_inv)
    C = _tangent_covariance(X[keep], b[keep], z[keep], u_j[keep], U, K, depth_noise)
    pose = se3.to_pose_vector(U)
    cov = pose_vector_covariance_from_tangent(pose, 0.5 * (C + C.T))
    return PairMotion(pose, cov, True, count, np.stack((u_i[keep], u_j[keep]), axis=1))


def geometric_rpr(
    sequence: Sequence, *, depth_noise: float = DEFAULT_DEPTH_NOISE, progress: bool = True,
    on_pair: Callable[[int, PairMotion], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`rgbd_motion` over every pair of consecutive frames of an RGB-D sequence; ``on_pair(k, motion)``,
    where given, sees each pair's :class:`PairMotion` into frame k (a recording of its tracks).

    Returns
    -------
    rpr_pose : ndarray of shape (N - 1, 6)
        Pose vectors of the motions (NaN where not valid).
    rpr_log_var : ndarray of shape (N - 1, 6)
        Per-axis log-variances (the diagonal of each covariance, within the predictions file's
        :data:`~vkfpos_filter.predictions.LOG_VAR_RANGE`; NaN where not valid).
    rpr_valid : ndarray of bool, shape (N - 1,)
    """
    from tqdm import tqdm

    if sequence.intrinsics is None or not sequence.has_depth:
        raise InputError(f"{sequence.name}: the geometric RPR needs depth and intrinsics, which it lacks")
    n = len(sequence)
    pose, log_var, valid = np.full((n - 1, 6), np.nan), np.full((n - 1, 6), np.nan), np.zeros(n - 1, bool)
    bounds = log_var_bounds(6)
    previous, depth = sequence.read_image(0), sequence.read_depth(0)
    for k in tqdm(range(n - 1), desc=f"{sequence.name} geometry", unit="pair", disable=not progress):
        current = sequence.read_image(k + 1)
        motion = rgbd_motion(previous, depth, current, sequence.intrinsics, depth_noise=depth_noise)
        if on_pair is not None:
            on_pair(k + 1, motion)
        if motion.valid:
            pose[k], log_var[k], valid[k] = motion.pose, np.clip(np.log(np.diag(motion.cov)), *bounds), True
        previous, depth = current, sequence.read_depth(k + 1)
    return pose, log_var, valid


def with_geometric_rpr(
    predictions: Predictions, sequence: Sequence, *, progress: bool = True,
    on_pair: Callable[[int, PairMotion], None] | None = None,
) -> Predictions:  # fmt: skip
    """``predictions`` (of ``sequence``'s frames) with their RPR replaced by :func:`geometric_rpr`'s, the
    steps it cannot answer marked missing (``rpr_valid``; the filter bridges them)."""
    pose, log_var, valid = geometric_rpr(sequence, progress=progress, on_pair=on_pair)
    return dataclasses.replace(predictions, rpr_pose=pose, rpr_log_var=log_var, rpr_valid=valid,
                               source=f"{predictions.source} (geometric RPR)")  # fmt: skip
