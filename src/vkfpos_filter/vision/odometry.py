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
Where frame i + 1's depth is given too (:func:`geometric_rpr` always gives it), that motion is refined on
the inlier tracks and a grid of frame i's depth against frame i + 1's depth together, by Gauss-Newton
(:func:`vkfpos_filter.vision.rgbd_alignment.align`, which derives both residuals and their Jacobians): the depth
pins the motion across the room's surfaces, which the tracks' sub-pixel errors leave loose, as in dense
RGB-D odometry with a geometric term (Kerl, Sturm & Cremers 2013; Open3D's hybrid term).

Covariance: the Gauss-Newton covariance of the right perturbation ``delta = (rho, theta)`` of the motion,
``C = (sum_k J_k^T S_k^-1 J_k + sum_m w_m J_m^T J_m / s_w^2)^-1`` over the tracks (pixel noise estimated,
the depth's noise ``sigma_z = c z^2`` carried in) and the depth samples (scale estimated, Huber's weights),
derived in :mod:`vkfpos_filter.vision.rgbd_alignment`. That covariance takes the residuals' errors as independent;
they are not: Lucas-Kanade's errors lean alike across the image (pixel locking, aliased textures) and the
depth samples share the interpolation of frame i + 1's image, so what the residuals show is only their
independent part. ``C`` is therefore multiplied by :data:`COVARIANCE_INFLATION` (by
:data:`TRACKS_COVARIANCE_INFLATION` where the tracks alone answer), chosen so that the mean NEES of the
motions is about 6 on selection trajectories of the demo room (seeds 100-109, exact and Kinect-like depth,
which no result reports; ``benchmarks/odometry.py`` measures it on fresh ones). ``C`` is then carried
into the pose-vector chart (:func:`vkfpos_filter.lie.gaussian.pose_vector_covariance_from_tangent`); the
predictions file and the filter take its per-axis diagonal.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..data.motion_prior import DEFAULT_MAX_SPEED
from ..data.predictions import log_var_bounds
from ..errors import InputError
from ..lie import _se3, se3
from ..lie.gaussian import pose_vector_covariance_from_tangent
from .camera import Camera, checked_camera, checked_distortion, checked_intrinsics, undistort_depth, undistort_pixels
from .monocular import BIAS_EVERY, BIAS_MEASUREMENTS, BIAS_WINDOW, monocular_motion, window_bias
from .rgbd_alignment import InverseDepth, Tracks, align
from .tracking import (
    MAX_TRACK_ERROR,
    TRACKS_COVARIANCE_INFLATION,
    PairMotion,
    gray,
    grey_pair,
    missing_motion,
    track_corners,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from ..data.predictions import Predictions
    from ..datasets import Sequence

__all__ = [
    "PairMotion", "rgbd_motion", "pair_motion", "FrameOdometry", "geometric_rpr", "with_geometric_rpr",
    "file_terms", "checked_depth", "DEFAULT_DEPTH_NOISE", "DEPTH_MEDIAN_RANGE",
    "MIN_INLIERS", "MAX_TRACK_ERROR", "COVARIANCE_INFLATION", "TRACKS_COVARIANCE_INFLATION",
]  # fmt: skip

#: sigma_z = c z^2 (m) of the depth: a Kinect's is about 1.4e-3 z^2 (Khoshelham & Elberink 2012).
DEFAULT_DEPTH_NOISE = 1.5e-3
#: The range (m) a camera's depth image's median valid depth lies in; outside it the depth is in another
#: unit (raw millimetres read as metres: a median of about 1000-5000 "m"; or metres read as millimetres).
DEPTH_MEDIAN_RANGE = (0.05, 50.0)
#: Fewest PnP inliers (and corners, and tracks) a motion needs.
MIN_INLIERS = 15
#: Least share of the depth-backed tracks that PnP must keep as inliers.
MIN_INLIER_SHARE = 0.3
#: RANSAC's reprojection threshold (pixels).
RANSAC_THRESHOLD = 1.0
#: Factor on the Gauss-Newton covariance for the residuals' correlated errors with frame j's depth (module
#: notes; with the tracks alone, TRACKS_COVARIANCE_INFLATION).
COVARIANCE_INFLATION = 8.0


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


def rgbd_motion(
    image_i: np.ndarray, depth_i: np.ndarray, image_j: np.ndarray, K: np.ndarray, *,
    depth_j: np.ndarray | None = None, depth_noise: float = DEFAULT_DEPTH_NOISE,
    distortion: np.ndarray | None = None,
) -> PairMotion:  # fmt: skip
    """The motion ``T_i^-1 T_j`` of a camera from frame i (with depth) to frame j (module notes).

    Parameters
    ----------
    image_i, image_j : ndarray of shape (H, W, 3) or (H, W)
        RGB (or grey) uint8 images.
    depth_i, depth_j : ndarray of shape (H, W)
        The frames' z-depth (m), registered to their images; 0 or NaN where unknown. Without ``depth_j``
        the motion rests on the tracks alone (PnP), about ten times less accurate.
    K : ndarray of shape (3, 3)
        Pinhole intrinsics, OpenCV's convention (pixel centres at whole coordinates).
    depth_noise : float
        c of the depth's sigma_z = c z^2 (m).
    distortion : ndarray, optional
        OpenCV's distortion coefficients of the images (:mod:`vkfpos_filter.vision.camera`); None: undistorted.

    Returns
    -------
    PairMotion
    """
    gray_i, gray_j = grey_pair(image_i, image_j)
    K = checked_camera(K, gray_i)
    depth_i = np.asarray(depth_i, dtype=np.float64)
    for depth in (depth_i,) if depth_j is None else (depth_i, np.asarray(depth_j)):
        if depth.shape != gray_i.shape:
            raise InputError(f"the depth image is {depth.shape[1]}x{depth.shape[0]}, its colour image "
                             f"{gray_i.shape[1]}x{gray_i.shape[0]}: they must be registered, of one size")  # fmt: skip
        checked_depth(depth)
    if distortion is not None:  # into the undistorted pinhole (vkfpos_filter.vision.camera)
        depth_i = undistort_depth(depth_i, K, distortion).astype(np.float64)
        depth_j = None if depth_j is None else undistort_depth(depth_j, K, distortion)
    u_i, u_j = (undistort_pixels(u, K, distortion) for u in track_corners(gray_i, gray_j))
    if len(u_i) < MIN_INLIERS:
        return missing_motion(f"{len(u_i)} tracked corners (a textureless view?)")
    z, good = _depth_at(depth_i, u_i)
    if good.sum() < MIN_INLIERS:
        return missing_motion(f"{int(good.sum())} tracked corners with depth")
    u_i, u_j, z = u_i[good], u_j[good], z[good]
    b = np.column_stack((u_i, np.ones(len(u_i)))) @ np.linalg.inv(K).T  # b_k = K^-1 (u, v, 1)
    X = b * z[:, None]
    found, rvec, tvec, inliers = cv2.solvePnPRansac(
        X, u_j, K, None, iterationsCount=100, reprojectionError=RANSAC_THRESHOLD, flags=cv2.SOLVEPNP_ITERATIVE
    )
    count = 0 if inliers is None else len(inliers)
    if not found or count < max(MIN_INLIERS, MIN_INLIER_SHARE * len(X)):
        return missing_motion(f"{count} PnP inliers of {len(X)} tracks", count)
    keep = inliers[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(X[keep], u_j[keep], K, None, rvec, tvec)
    U_inv = np.eye(4)
    U_inv[:3, :3], U_inv[:3, 3] = cv2.Rodrigues(rvec)[0], tvec[:, 0]
    U = _se3.inverse(U_inv)
    tracks = Tracks(U, X[keep], b[keep], z[keep], u_j[keep], K, depth_noise)
    if depth_j is None:
        U, C = align(U, tracks)
        C = TRACKS_COVARIANCE_INFLATION * C
    else:
        U, C = align(U, tracks, InverseDepth(depth_j), InverseDepth(depth_i).samples(K))
        C = COVARIANCE_INFLATION * C
    pose = se3.to_pose_vector(U)
    cov = pose_vector_covariance_from_tangent(pose, 0.5 * (C + C.T))
    return PairMotion(pose, cov, True, count, np.stack((u_i[keep], u_j[keep]), axis=1), model="rgbd")


def pair_motion(
    image_i: np.ndarray, depth_i: np.ndarray | None, image_j: np.ndarray, depth_j: np.ndarray | None,
    camera: Camera, dt: float, *, depth_noise: float = DEFAULT_DEPTH_NOISE,
    bias: np.ndarray | None = None,
) -> PairMotion:  # fmt: skip
    """The geometric motion of a pair ``dt`` seconds apart seen by ``camera`` (K and its lens distortion):
    :func:`rgbd_motion` where both frames have depth, else :func:`vkfpos_filter.vision.monocular.monocular_motion`
    (with its ``bias``, measured over a window: :func:`vkfpos_filter.vision.monocular.window_bias`)."""
    K, distortion = camera
    if depth_i is not None and depth_j is not None:
        return rgbd_motion(image_i, depth_i, image_j, K, depth_j=depth_j, depth_noise=depth_noise,
                           distortion=distortion)  # fmt: skip
    return monocular_motion(image_i, image_j, K, dt=dt, distortion=distortion, bias=bias)


class FrameOdometry:
    """The geometric RPR frame by frame: each frame's motion from the one before (:func:`pair_motion`); for
    a monocular step, the bias of its rotation measured over the last
    :data:`~vkfpos_filter.vision.monocular.BIAS_WINDOW` steps every :data:`~vkfpos_filter.vision.monocular.BIAS_EVERY`
    steps, the mean of the last :data:`~vkfpos_filter.vision.monocular.BIAS_MEASUREMENTS` taken out.

    >>> odometry = FrameOdometry(Camera(K, None))
    >>> odometry.step(image_0, None, 0.0)  # None: the first frame has no motion
    >>> motion = odometry.step(image_1, None, 1 / 30)
    """

    def __init__(
        self, camera: Camera, *, depth_noise: float = DEFAULT_DEPTH_NOISE, max_speed: float = DEFAULT_MAX_SPEED
    ) -> None:  # fmt: skip
        distortion = None if camera.distortion is None else checked_distortion(camera.distortion, "the camera")
        self.camera = Camera(checked_intrinsics(camera.K, "the camera's K"), distortion)
        self.depth_noise, self.max_speed = depth_noise, max_speed
        self._images: deque[np.ndarray] = deque(maxlen=BIAS_WINDOW + 1)  # the window's, the latest last
        self._depth: np.ndarray | None = None  # the latest frame's
        self._biases: deque[np.ndarray] = deque(maxlen=BIAS_MEASUREMENTS)
        self._steps = 0

    def snapshot(self) -> tuple:
        """The stream's state, for :meth:`restore` (the frames are not copied: the stream never changes one)."""
        return list(self._images), self._depth, list(self._biases), self._steps

    def restore(self, snapshot: tuple) -> None:
        """Put the stream back as it was when :meth:`snapshot` gave ``snapshot`` (a failed step undone)."""
        images, self._depth, biases, self._steps = snapshot
        self._images = deque(images, maxlen=self._images.maxlen)
        self._biases = deque(biases, maxlen=self._biases.maxlen)

    def step(self, image: np.ndarray, depth: np.ndarray | None, dt: float) -> PairMotion | None:
        """The motion from the frame before to ``image`` (with its ``depth`` (m) or None), ``dt`` seconds
        later; None for the first frame. Both are copied: a caller may reuse its buffers. A depth whose valid
        values do not look like a camera's (:func:`checked_depth`) is an InputError."""
        grey = gray(image)
        if self._images and grey.shape != self._images[-1].shape:
            (h, w), (h0, w0) = grey.shape, self._images[-1].shape
            raise InputError(f"`image` is {w}x{h} and the frame before {w0}x{h0}: the geometric RPR needs frames "
                             "of one size")  # fmt: skip
        if not self._images:
            checked_camera(self.camera.K, grey, "the camera's K")
        if depth is not None and np.shape(depth) != grey.shape:
            raise InputError(f"`depth` is {'x'.join(map(str, np.shape(depth)[::-1]))} and `image` "
                             f"{grey.shape[1]}x{grey.shape[0]}: a depth image is registered to its image, of its "
                             "size")  # fmt: skip
        image = grey.copy() if grey is image else grey  # (gray converts a colour image into a new array)
        self._images.append(image)
        depth_i, self._depth = self._depth, None if depth is None else np.array(depth)
        if len(self._images) == 1:
            return None
        image_i, self._steps = self._images[-2], self._steps + 1
        if depth is None and self._steps % BIAS_EVERY == 0:
            steps = len(self._images) - 1
            measured = window_bias(self._images[0], image, self.camera.K, steps=steps,
                                   distortion=self.camera.distortion)  # fmt: skip
            if measured is not None:
                self._biases.append(measured)
        bias = np.mean(self._biases, axis=0) if self._biases and depth is None else None
        motion = pair_motion(image_i, depth_i, image, depth, self.camera, dt, depth_noise=self.depth_noise,
                             bias=bias)  # fmt: skip
        speed = float(np.linalg.norm(motion.pose[:3])) / dt if motion.valid and dt > 0 else 0.0
        if speed > self.max_speed:  # a depth in a wrong unit, a mismatched pair: no camera moves so
            return missing_motion(f"{speed:.3g} m/s, faster than the {self.max_speed:g} m/s bound (--max-speed)",
                                  motion.inliers)  # fmt: skip
        return motion


def checked_depth(depth: np.ndarray, name: str = "depth") -> None:
    """An InputError naming ``name`` and the figure seen unless the valid (finite, positive) depths of
    ``depth`` (H, W) have their median in DEPTH_MEDIAN_RANGE metres: a depth in another unit would be
    filtered as if right (millimetres read as metres move the camera by metres a frame)."""
    values = np.asarray(depth, dtype=np.float64)
    valid = values[np.isfinite(values) & (values > 0)]
    if valid.size == 0:
        return  # no valid depth: the step is missing, with its reason
    median = float(np.median(valid))
    lo, hi = DEPTH_MEDIAN_RANGE
    if not lo <= median <= hi:
        raise InputError(f"`{name}`: the valid depths' median is {median:.4g} m, not a camera's ({lo:g}-{hi:g} m): "
                         "a depth in another unit? (metres are expected: millimetres / 1000; a depth image's "
                         "values per metre are --depth-scale)")  # fmt: skip


def file_terms(motion: PairMotion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A valid motion in the predictions file's terms: its pose vector (6,), per-axis log-variances (6,) held
    within :data:`~vkfpos_filter.data.predictions.LOG_VAR_RANGE`, and its covariance (6, 6) with that diagonal
    (a variance held there scales its row and column, so the correlations stay)."""
    variance = np.diag(motion.cov)
    log_var = np.clip(np.log(variance), *log_var_bounds(6))
    scale = np.sqrt(np.exp(log_var) / variance)
    return motion.pose, log_var, motion.cov * scale[:, None] * scale[None, :]


def geometric_rpr(
    sequence: Sequence, *, depth_noise: float = DEFAULT_DEPTH_NOISE, progress: bool = True,
    on_pair: Callable[[int, PairMotion], None] | None = None, max_speed: float = DEFAULT_MAX_SPEED,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The geometric RPR over every pair of consecutive frames: :func:`rgbd_motion` where the sequence has
    depth, :func:`vkfpos_filter.vision.monocular.monocular_motion` (the rotation; the translation left to the
    motion prior) where it has none; ``on_pair(k, motion)``, where given, sees each pair's
    :class:`PairMotion` into frame k (a recording of its tracks). A motion faster than ``max_speed`` (m/s) is
    missing (:class:`FrameOdometry`).

    Returns
    -------
    rpr_pose : ndarray of shape (N - 1, 6)
        Pose vectors of the motions (NaN where not valid).
    rpr_log_var : ndarray of shape (N - 1, 6)
        Per-axis log-variances (the diagonal of each covariance, within the predictions file's
        :data:`~vkfpos_filter.data.predictions.LOG_VAR_RANGE`; NaN where not valid).
    rpr_valid : ndarray of bool, shape (N - 1,)
    """
    return _geometric_terms(sequence, depth_noise, progress, on_pair, max_speed)[:3]


def _geometric_terms(sequence, depth_noise, progress, on_pair, max_speed, skip_unreadable=False):
    """:func:`geometric_rpr`'s arrays and the motions' covariances (N - 1, 6, 6) (:func:`file_terms`). With
    ``skip_unreadable`` an image that cannot be read makes the steps into and out of it missing, and the
    odometry starts afresh at the next readable frame."""
    from tqdm import tqdm

    from ..datasets import ImageReadError

    if sequence.intrinsics is None:
        raise InputError(f"{sequence.name}: the geometric RPR needs the camera's intrinsics, which it lacks "
                         "(--intrinsics fx,fy,cx,cy or an OpenCV calibration file)")  # fmt: skip
    n, camera, rgbd = len(sequence), Camera(sequence.intrinsics, sequence.distortion), sequence.has_depth
    pose, log_var, valid = np.full((n - 1, 6), np.nan), np.full((n - 1, 6), np.nan), np.zeros(n - 1, bool)
    cov = np.full((n - 1, 6, 6), np.nan)
    dt = np.diff(sequence.timestamps)
    if not rgbd and not np.all(dt > 0):
        k = int(np.argmax(~(dt > 0)))
        raise InputError(f"{sequence.name}: frame {k + 1} is not later than frame {k}; the monocular RPR needs "
                         "increasing timestamps (its motion prior is a speed)")  # fmt: skip
    odometry, unreadable = None, None  # the odometry since the last unreadable frame, and that frame

    def step(k):
        try:
            image = sequence.read_image(k)
        except ImageReadError:
            if not skip_unreadable:
                raise
            return missing_motion(f"frame {k} unreadable")
        try:
            return odometry.step(image, sequence.read_depth(k) if rgbd else None, float(dt[k - 1]) if k else 0.0)
        except InputError as error:
            raise InputError(f"{sequence.name}: frame {k}: {error}") from error

    mode = "RGB-D" if rgbd else "monocular"
    for k in tqdm(range(n), desc=f"{sequence.name} geometry ({mode})", unit="frame", disable=not progress):
        if odometry is None:
            odometry = FrameOdometry(camera, depth_noise=depth_noise, max_speed=max_speed)
        motion = step(k)
        if motion is not None and motion.reason.startswith(f"frame {k} unreadable"):
            odometry, unreadable = None, k  # afresh after it
        elif motion is None and k and unreadable == k - 1:  # the first frame after an unreadable one
            motion = missing_motion(f"frame {k - 1} unreadable")
        if k == 0 or motion is None:
            continue
        if on_pair is not None:
            on_pair(k, motion)
        if motion.valid:
            (pose[k - 1], log_var[k - 1], cov[k - 1]), valid[k - 1] = file_terms(motion), True
    return pose, log_var, valid, cov


def with_geometric_rpr(
    predictions: Predictions, sequence: Sequence, *, progress: bool = True,
    on_pair: Callable[[int, PairMotion], None] | None = None, max_speed: float = DEFAULT_MAX_SPEED,
    skip_unreadable: bool = False,
) -> Predictions:  # fmt: skip
    """``predictions`` (of ``sequence``'s frames) with their RPR replaced by :func:`geometric_rpr`'s, its full
    covariances (``rpr_cov``) with it, the steps it cannot answer (or faster than ``max_speed``, m/s; or, with
    ``skip_unreadable``, into and out of an unreadable image) marked missing (``rpr_valid``; the filter
    bridges them)."""
    pose, log_var, valid, cov = _geometric_terms(sequence, DEFAULT_DEPTH_NOISE, progress, on_pair, max_speed,
                                                 skip_unreadable)  # fmt: skip
    return dataclasses.replace(predictions, rpr_pose=pose, rpr_log_var=log_var, rpr_valid=valid, rpr_cov=cov,
                               source=f"{predictions.source} (geometric RPR)")  # fmt: skip
