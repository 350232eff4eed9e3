"""Relative motion from one camera (no depth): the rotation from the tracks, the translation left to the
motion prior.

One camera's tracks fix the rotation between two frames, and the direction of the translation only where
the parallax resolves it; its length never. :func:`monocular_motion` fits two models to the tracks of
:func:`vkfpos_filter.vision.tracking.track_corners` (bearings ``n = K^-1 (u, v, 1)``):

- **rotation alone**: ``U = (R, 0)``, each bearing of frame i seen at ``pi(R^T n_i)`` in frame j; ``R`` from
  the bearings' SVD (Kabsch), the inliers kept by their pixel residual, then Gauss-Newton on the residuals
  ``r_k = pi(R^T n_i,k) - u_j,k`` with ``J_k = P_k [Y_k]x`` (``Y_k = R^T n_i,k``; the right perturbation
  ``U Exp((0, theta))``, as in :mod:`vkfpos_filter.vision.rgbd_alignment`);
- **essential matrix** (:func:`essential_rotation`: five points in RANSAC, ``cv2.findEssentialMat`` and
  ``cv2.recoverPose``): the rotation and the direction of translation ``d`` (frame j), with the Sampson
  residuals ``e_k / |grad e_k|`` of ``e_k = n_j,k^T [d]x R^T n_i,k`` and their Jacobians on ``theta``,
  ``n_j^T [d]x [R^T n_i]x``, and on the direction across ``d``, ``(R^T n_i x n_j)^T``; the rotation's
  covariance is the theta block of the inverse information, the direction marginalized.

The criterion, per pair: the rotation alone explains the tracks when the median pixel residual it leaves
(the parallax the translation causes) is under :data:`MIN_PARALLAX`; then it is the answer, since a
five-point fit on parallax that small flips between the twofold ambiguities of the essential matrix. Above
it, the essential matrix's rotation, where RANSAC keeps :data:`MIN_INLIERS` tracks.

What the filter is given: the rotation with the covariance ``s^2 (sum_k J_k^T J_k)^-1 + b^2 I``
(``s`` the residuals' scale, estimated), and a translation of zero with the variance
``(MONOCULAR_SPEED dt)^2`` an axis. The first term is the tracks' noise; the second the bias that the
translation leaves in a rotation fitted alone: a sideways step ``t`` reads as a turn of ``t mean(1/z)``,
which the residuals cannot show, while the parallax they do show is ``t`` times the spread of ``1/z``
over the tracks. So ``b = PARALLAX_BIAS p / f`` from the median parallax ``p`` (pixels; ``f`` the focal
length), small for a pure rotation and growing with the step. That bias persists from step to step while
the camera moves the same way, and a filter that takes the steps as independent integrates it as if it
averaged out; so the factor was chosen for the rotation integrated over 30 steps (a second at 30 Hz):
its NEES is about 3 on the demo room's selection trajectories (seeds 100-109), a single step's about 0.1.

Where the caller gives it (:func:`window_bias` on an image :data:`BIAS_WINDOW` steps back), that bias is
measured, not only allowed for. Over the window the parallax is several steps' worth, and where its median
exceeds :data:`MIN_WINDOW_PARALLAX` the essential matrix resolves it: on the window's tracks the rotation
alone and the essential matrix's differ by the turn the window's translation reads as, ``beta_w = Log(R_E^T
R_alone)``. To first order that turn is linear in the translation (``A t``, ``A`` set by the scene's inverse
depths), so where the camera's velocity holds over the window a step's is ``beta_w / steps``, and the step's
rotation is taken as ``R Exp(-beta_w / steps)`` (model "windowed"); a correction beyond ``3 b`` (an essential
matrix that flipped) is refused. A stream (:class:`vkfpos_filter.vision.odometry.FrameOdometry`) measures it every
:data:`BIAS_EVERY` steps and takes the mean of its last :data:`BIAS_MEASUREMENTS` measurements, which costs
half the tracking and averages the essential matrices' errors. What is left (the velocity's change over the
window, the essential matrix's own error shared among the steps) takes ``b`` with :data:`WINDOWED_BIAS` for
:data:`PARALLAX_BIAS`, chosen by the same criterion (the 30-step NEES 2.9 on seeds 100-109, a step's 0.12). On
those seeds the rotation's error fell from 0.274 to 0.191 deg RMS a frame (median of the ten).

The essential matrix's rotation takes its residuals' term times
:data:`~vkfpos_filter.vision.tracking.TRACKS_COVARIANCE_INFLATION`, the factor for the tracks' correlated errors
that PnP on the tracks alone takes too. The translation is left to the motion prior, a random walk of the
position at that speed, and to the APR; its NEES is under 1 wherever the camera moves slower than that
(``tests/vision/test_monocular.py``).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..data.motion_prior import HANDHELD_SPEED
from ..errors import InputError
from ..lie import _so3
from ..lie.gaussian import pose_vector_covariance_from_tangent
from .camera import checked_camera, undistort_pixels
from .rgbd_alignment import projection_jacobian
from .tracking import TRACKS_COVARIANCE_INFLATION, PairMotion, grey_pair, missing_motion, track_corners

__all__ = [
    "monocular_motion", "window_bias", "rotation_from_bearings", "essential_rotation", "MONOCULAR_SPEED",
    "MIN_PARALLAX", "PARALLAX_BIAS",
    "BIAS_WINDOW", "MIN_WINDOW_PARALLAX", "WINDOWED_BIAS", "BIAS_EVERY", "BIAS_MEASUREMENTS",
]  # fmt: skip

#: The motion prior's speed (m/s, an axis) that the translation of a monocular step is left to.
MONOCULAR_SPEED = HANDHELD_SPEED
#: The median parallax (pixels) under which the rotation alone answers (module notes).
MIN_PARALLAX = 2.0
#: Fewest tracks (inliers) a rotation needs.
MIN_INLIERS = 15
#: Inliers: a residual under this many pixels, or three robust standard deviations if more.
INLIER_THRESHOLD = 1.0
#: The rotation's error an axis that the unmodelled translation leaves, per pixel of the median parallax,
#: as it adds up over 30 steps (module notes).
PARALLAX_BIAS = 7.0
#: Steps of the window over which the bias of a rotation fitted alone is measured (module notes).
BIAS_WINDOW = 10
#: A stream measures that bias every this many steps, and takes the mean of its last BIAS_MEASUREMENTS.
BIAS_EVERY, BIAS_MEASUREMENTS = 2, 3
#: The median parallax (pixels) a window needs for its essential matrix to measure that bias.
MIN_WINDOW_PARALLAX = 0.5
#: PARALLAX_BIAS for what is left of the bias once measured over the window.
WINDOWED_BIAS = 4.5


def _bearings(pixels, K):
    """K^-1 (u, v, 1) (n, 3)."""
    return np.column_stack((pixels, np.ones(len(pixels)))) @ np.linalg.inv(K).T


def rotation_from_bearings(n_i: np.ndarray, n_j: np.ndarray) -> np.ndarray:
    """The rotation R (3, 3) of ``U = T_i^-1 T_j`` that best takes unit bearings n_i (n, 3) of frame i to
    n_j of frame j, ``n_j ~ R^T n_i`` in least squares (Kabsch: the SVD of ``sum n_i n_j^T``)."""
    A, _, Bt = np.linalg.svd(n_i.T @ n_j)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Bt.T @ A.T))])
    return (Bt.T @ D @ A.T).T


def _rotation_residuals(R, b_i, u_j, K):
    """Pixel residuals (n, 2) of the rotation alone and their Jacobians (n, 2, 3) on theta."""
    Y = b_i @ R  # R^T n_i, row by row
    r = (Y[:, :2] / Y[:, 2:]) * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]] - u_j
    return r, projection_jacobian(Y, K) @ _so3.hat(Y)  # J_k = P_k [Y_k]x


def _fit_rotation(b_i, u_j, K):
    """The rotation alone: R, its inliers (bool, n), their pixel residuals (m, 2) and Jacobians (m, 2, 3)."""
    n_i = b_i / np.linalg.norm(b_i, axis=1, keepdims=True)
    n_j = _bearings(u_j, K)
    n_j /= np.linalg.norm(n_j, axis=1, keepdims=True)
    inliers = np.ones(len(b_i), bool)
    for _ in range(3):
        R = rotation_from_bearings(n_i[inliers], n_j[inliers])
        error = np.linalg.norm(_rotation_residuals(R, b_i, u_j, K)[0], axis=1)
        inliers = error < max(INLIER_THRESHOLD, 3.0 * 1.4826 * float(np.median(error)))
        if inliers.sum() < MIN_INLIERS:  # too few for a rotation (the caller says so)
            return R, inliers, *_rotation_residuals(R, b_i[inliers], u_j[inliers], K)
    for _ in range(3):  # Gauss-Newton on the pixel residuals of the inliers
        r, J = _rotation_residuals(R, b_i[inliers], u_j[inliers], K)
        H, g = np.einsum("kai,kaj->ij", J, J), np.einsum("kai,ka->i", J, r)
        R = R @ _so3.exp(-np.linalg.solve(H, g))
    r, J = _rotation_residuals(R, b_i[inliers], u_j[inliers], K)
    return R, inliers, r, J


def _sampson(R_c, d, n_i, n_j, f):
    """The Sampson residuals (n,) (pixels, focal f) of ``e_k = n_j^T [d]x R_c n_i`` and their Jacobians (n, 5)
    on theta (``R_c -> Exp(-theta) R_c``) and the direction across d, with that basis (3, 2)."""
    d_x = _so3.hat(d)
    m = n_i @ R_c.T  # R_c n_i = R^T n_i
    e = np.einsum("ki,ij,kj->k", n_j, d_x, m)  # e_k = n_j^T [d]x R^T n_i
    J_theta = np.einsum("ki,ij,kjl->kl", n_j, d_x, _so3.hat(m))  # n_j^T [d]x [R^T n_i]x
    across = np.linalg.svd(d[None])[2][1:].T  # (3, 2): the directions across d
    J_d = np.cross(m, n_j) @ across  # e_k = d . (m_k x n_j,k)
    Em, Etn = m @ d_x.T, n_j @ d_x  # E n_i and E^T n_j with E = [d]x R^T
    scale = f / np.sqrt(Em[:, 0] ** 2 + Em[:, 1] ** 2 + Etn[:, 0] ** 2 + Etn[:, 1] ** 2)  # to pixels
    return e * scale, np.column_stack((J_theta, J_d)) * scale[:, None], across


def essential_rotation(
    u_i: np.ndarray, u_j: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The rotation (3, 3) of ``T_i^-1 T_j`` that the essential matrix of matched undistorted pixels u_i, u_j
    (n, 2; float64) gives, refined with its direction by Gauss-Newton on the inliers' Sampson residuals; its
    inliers (bool, n), those residuals (m,) in pixels and their Jacobians (m, 5); None where RANSAC finds no
    matrix with MIN_INLIERS inliers."""
    E, mask = cv2.findEssentialMat(u_i, u_j, K, cv2.RANSAC, 0.999, INLIER_THRESHOLD)
    if E is None or E.shape != (3, 3):
        return None
    count, R_c, d, mask = cv2.recoverPose(E, u_i, u_j, K, mask=mask)
    inliers = mask[:, 0] > 0
    if count < MIN_INLIERS or inliers.sum() < MIN_INLIERS:
        return None
    d = d[:, 0] / np.linalg.norm(d[:, 0])
    n_i, n_j = _bearings(u_i[inliers], K), _bearings(u_j[inliers], K)
    for _ in range(5):
        e, J, across = _sampson(R_c, d, n_i, n_j, K[0, 0])
        step = -np.linalg.solve(J.T @ J, J.T @ e)
        R_c = _so3.exp(-step[:3]) @ R_c
        d = d + across @ step[3:]
        d /= np.linalg.norm(d)
    e, J, _ = _sampson(R_c, d, n_i, n_j, K[0, 0])
    return R_c.T, inliers, e, J


def _tracked_rotation(image_i, image_j, K, distortion):
    """The corners of frame i tracked into frame j (undistorted pixels, (n, 2) each) and the rotation alone
    fitted to them (:func:`_fit_rotation`): (u_i, u_j, R, inliers, r, J), or the missing PairMotion saying
    why where too few tracks fit one rotation."""
    u_i, u_j = (undistort_pixels(u, K, distortion) for u in track_corners(*grey_pair(image_i, image_j)))
    if len(u_i) < MIN_INLIERS:
        return missing_motion(f"{len(u_i)} tracked corners (a textureless view?)")
    R, inliers, r, J = _fit_rotation(_bearings(u_i, K), u_j, K)
    if inliers.sum() < MIN_INLIERS:
        return missing_motion(f"{int(inliers.sum())} of {len(u_i)} tracks fit one rotation", int(inliers.sum()))
    return u_i, u_j, R, inliers, r, J


def window_bias(
    image_w: np.ndarray, image_j: np.ndarray, K: np.ndarray, *, steps: int, distortion: np.ndarray | None = None
) -> np.ndarray | None:
    """The turn (3,) (rad, frame j's axes) a rotation fitted alone carries a step, measured over the window
    from frame w to frame j, ``steps`` (>= 2) steps later: ``Log(R_E^T R_alone) / steps`` on the window's
    tracks (module notes); None where the window's parallax or its essential matrix does not resolve it."""
    fit = _tracked_rotation(image_w, image_j, K, distortion) if steps >= 2 else None
    if fit is None or isinstance(fit, PairMotion):  # a missing motion: too few tracks
        return None
    u_w, u_j, R_alone, _, r, _ = fit
    if np.median(np.linalg.norm(r, axis=1)) <= MIN_WINDOW_PARALLAX:
        return None
    essential = essential_rotation(u_w, u_j, K)
    return None if essential is None else _so3.log(essential[0].T @ R_alone) / steps


def monocular_motion(
    image_i: np.ndarray, image_j: np.ndarray, K: np.ndarray, *, dt: float, distortion: np.ndarray | None = None,
    bias: np.ndarray | None = None,
) -> PairMotion:  # fmt: skip
    """The motion ``T_i^-1 T_j`` of one camera from frame i to frame j, ``dt`` seconds apart: its rotation
    from the tracks, its translation zero with the motion prior's ``MONOCULAR_SPEED dt`` (m, an axis; module
    notes).

    Parameters
    ----------
    image_i, image_j : ndarray of shape (H, W, 3) or (H, W)
        RGB (or grey) uint8 images.
    K : ndarray of shape (3, 3)
        Pinhole intrinsics, OpenCV's convention.
    dt : float
        Seconds from frame i to frame j (> 0).
    distortion : ndarray, optional
        OpenCV's distortion coefficients of the images (:mod:`vkfpos_filter.vision.camera`); None: undistorted.
    bias : ndarray of shape (3,), optional
        The turn a rotation fitted alone carries a step, measured over a window (:func:`window_bias`),
        taken out where the step is fitted by the rotation alone (module notes). None: only allowed for.

    Returns
    -------
    PairMotion
        ``model`` "rotation", "windowed" (the rotation alone, ``bias`` taken out) or "essential".
    """
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"`dt` must be positive and finite seconds from frame i to frame j, got {dt!r}")
    K = checked_camera(K, image_i)
    fit = _tracked_rotation(image_i, image_j, K, distortion)
    if isinstance(fit, PairMotion):  # missing, with its reason
        return fit
    u_i, u_j, R, inliers, r, J = fit
    model, parallax = "rotation", float(np.median(np.linalg.norm(r, axis=1)))
    r, J = r.reshape(-1), J.reshape(-1, 3)
    if parallax > MIN_PARALLAX:
        essential = essential_rotation(u_i, u_j, K)
        if essential is not None:
            model, (R, inliers, r, J) = "essential", essential
    bias_scale = PARALLAX_BIAS * parallax / K[0, 0]  # b
    if model == "rotation" and bias is not None and np.linalg.norm(bias) < 3.0 * bias_scale:  # more: a flip
        model, R, bias_scale = "windowed", R @ _so3.exp(-bias), WINDOWED_BIAS * parallax / K[0, 0]
    s2 = float(r @ r) / max(len(r) - J.shape[1], 1)  # the residuals' scale
    C_theta = s2 * np.linalg.inv(J.T @ J)[:3, :3]  # theta's, the direction marginalized
    if model != "essential":
        C_theta = C_theta + bias_scale**2 * np.eye(3)  # + b^2 I
    else:
        C_theta = TRACKS_COVARIANCE_INFLATION * C_theta
    C = np.zeros((6, 6))
    C[:3, :3], C[3:, 3:] = (MONOCULAR_SPEED * dt) ** 2 * np.eye(3), 0.5 * (C_theta + C_theta.T)
    pose = np.concatenate((np.zeros(3), _so3.log(R)))
    tracks = np.stack((u_i[inliers], u_j[inliers]), axis=1)
    return PairMotion(pose, pose_vector_covariance_from_tangent(pose, C), True, int(inliers.sum()), tracks, model=model)
