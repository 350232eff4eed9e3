"""Simulated trajectories and network predictions with known, honest covariances.

Used by the tests, the benchmarks and the examples: a handheld-like camera path
(or any real ground truth), and APR / RPR predictions drawn from the noise model
the filter assumes — Gaussian noise on the pose vector with the variances the
"network" reports — plus, optionally, gross APR outliers that claim the usual
small variance.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..data.predictions import Predictions
from ..errors import InputError
from ..lie import _se3, se3, so3
from ..lie._arrays import as_float_array, as_pose

if TYPE_CHECKING:
    from .._typing import ArrayLike, FloatArray

__all__ = ["handheld_trajectory", "simulate_predictions"]

#: Camera looking along world +x with world z up (OpenCV axes: x right, y down, z forward).
R_LOOK_ALONG_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def handheld_trajectory(
    n: int, *, fps: float = 30.0, speed: float = 0.35, extent: tuple = (1.5, 1.5, 0.3),
    centre: tuple = (0.0, 0.0, 1.4), tilt: float = 0.0, bounds: ArrayLike | None = None, seed: int = 0,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """A smooth handheld-like camera path: wandering position, turning gaze.

    Parameters
    ----------
    n : int
        Number of frames.
    fps : float
        Frame rate (Hz); timestamps are k / fps.
    speed : float
        Mean speed (m/s) the path is scaled to (slower where that speed would take it beyond ``bounds``).
    extent : (float, float, float)
        Amplitudes (m) of the motion along world x, y, z (z up), before the scaling to ``speed``.
    bounds : (float, float, float), optional
        The path stays within ``centre +- bounds`` whatever the speed (a room's walls).
    centre : (float, float, float)
        Centre of the motion (m).
    tilt : float
        Mean pitch of the gaze (rad, negative looks down).
    seed : int

    Returns
    -------
    timestamps : ndarray of shape (n,)
    poses : ndarray of shape (n, 4, 4)
        T_wc, camera axes as OpenCV's (z forward), world z up.
    """
    if int(n) < 1:
        raise InputError(f"`n` must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    t = np.arange(int(n)) / float(fps)
    frequencies = rng.uniform(0.03, 0.12, size=(3, 3))
    phases = rng.uniform(0, 2 * np.pi, size=(3, 3))
    weights = rng.uniform(0.5, 1.0, size=(3, 3))
    shape = np.sin(2 * np.pi * frequencies[..., None] * t + phases[..., None])  # (axis, component, time)
    path = np.einsum("ac,act->ta", weights / weights.sum(1, keepdims=True), shape) * np.asarray(extent)
    if n > 1:
        mean_speed = np.linalg.norm(np.diff(path, axis=0), axis=1).mean() * fps
        gain = speed / mean_speed if mean_speed > 0 else 1.0
        if bounds is not None:
            reach = np.abs(path).max(axis=0)
            fits = np.asarray(bounds, dtype=np.float64)[reach > 0] / reach[reach > 0]
            gain = min(gain, fits.min(initial=np.inf))  # the speed asked for, unless it leaves the bounds
        path = path * gain
    position = path + np.asarray(centre)
    yaw = 2.0 * np.sin(2 * np.pi * rng.uniform(0.02, 0.05) * t + rng.uniform(0, 2 * np.pi))
    pitch = tilt + 0.25 * np.sin(2 * np.pi * rng.uniform(0.05, 0.15) * t + rng.uniform(0, 2 * np.pi))
    roll = 0.1 * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * t + rng.uniform(0, 2 * np.pi))
    R_yaw = so3.exp(yaw[:, None] * np.array([0.0, 0.0, 1.0]))
    R_cam = so3.exp(np.stack((pitch, np.zeros_like(t), roll), axis=1))
    R_wc = R_yaw @ R_LOOK_ALONG_X @ R_cam
    return t, se3.from_rotation_translation(R_wc, position)


def _sigmas(value, name):
    value = np.asarray(value, dtype=np.float64)
    if value.shape == ():
        value = np.repeat(value, 2)
    if value.shape != (2,) or np.any(value <= 0) or np.any(~np.isfinite(value)):
        raise InputError(f"`{name}` must be two positive numbers (translation m, rotation rad), got {value}")
    return value


def _ar1(white, phi):
    """Unit-variance AR(1) sequences along axis 0: n_k = phi n_{k-1} + sqrt(1 - phi^2) w_k."""
    out = white.copy()
    for k in range(1, len(out)):
        out[k] = phi * out[k - 1] + np.sqrt(1.0 - phi**2) * white[k]
    return out


def simulate_predictions(
    timestamps: ArrayLike,
    poses: ArrayLike,
    *,
    apr_sigma: tuple[float, float] = (0.15, 0.05),
    rpr_sigma: tuple[float, float] = (0.005, 0.0035),
    outlier_rate: float = 0.0,
    outlier_distance: tuple[float, float] = (2.0, 5.0),
    apr_every: int = 1,
    log_var: str = "block",
    heteroscedastic: float = 0.0,
    sigma_correlation: float = 0.0,
    apr_correlation: float = 0.0,
    rpr_correlation: float = 0.0,
    seed: int = 0,
) -> Predictions:
    """APR and RPR predictions along a ground-truth path, as a network would give them.

    Each APR pose vector is the true one plus N(0, diag(sigma^2)) noise, each RPR
    pose vector the true relative one plus noise, and both report exactly those
    variances: the filter's model holds, so its NEES should be chi-square.

    Parameters
    ----------
    timestamps : array_like of shape (N,)
    poses : array_like of shape (N, 4, 4)
        Ground truth T_wc.
    apr_sigma, rpr_sigma : (float, float)
        Standard deviations (translation m, rotation rad) per axis.
    outlier_rate : float
        Share of APR frames replaced by a gross error: the translation moved by
        a uniform distance in ``outlier_distance`` (m) in a random direction,
        with the usual small variance claimed.
    apr_every : int
        Keep an APR on every k-th frame only (``apr_valid`` False elsewhere).
    log_var : {"block", "axis"}
        Layout of the reported log-variances.
    heteroscedastic : float
        Spread of the per-frame standard deviations: frame k draws ``sigma exp(h z_k)`` with
        ``z_k ~ N(0, 1)`` for the APR and for the RPR, and reports that frame's variance (0: every frame
        alike).
    sigma_correlation : float
        AR(1) coefficient in [0, 1) of those ``z_k`` over consecutive frames (0: drawn independently per
        frame; a network's reported variance, a function of the image, changes slowly).
    apr_correlation : float
        AR(1) coefficient phi in [0, 1) of the APR noise over consecutive frames, with the marginal
        variance kept at the reported one (consecutive images give nearly the same error); 0: white.
    rpr_correlation : float
        The same for the RPR noise (a bias that persists over frames drifts faster once chained).
    seed : int

    Returns
    -------
    Predictions
        With ``gt_pose`` set.
    """
    timestamps = as_float_array(timestamps, "timestamps", (len(np.atleast_1d(timestamps)),))
    poses = as_pose(poses, "poses")
    n = len(timestamps)
    if poses.shape != (n, 4, 4):
        raise InputError(f"expected `poses` of shape ({n}, 4, 4) to match the timestamps, got {poses.shape}")
    if log_var not in ("block", "axis"):
        raise InputError(f"`log_var` must be 'block' or 'axis', got {log_var!r}")
    apr_sigma, rpr_sigma = _sigmas(apr_sigma, "apr_sigma"), _sigmas(rpr_sigma, "rpr_sigma")
    if not (np.isfinite(heteroscedastic) and heteroscedastic >= 0):
        raise InputError(f"`heteroscedastic` must be a finite number >= 0, got {heteroscedastic}")
    correlations = (("sigma_correlation", sigma_correlation), ("apr_correlation", apr_correlation),
                    ("rpr_correlation", rpr_correlation))  # fmt: skip
    for name, phi in correlations:
        if not 0.0 <= phi < 1.0:
            raise InputError(f"`{name}` must lie in [0, 1), got {phi}")
    rng = np.random.default_rng(seed)
    gt_pose = se3.to_pose_vector(poses)
    spread = np.random.default_rng([seed, 1])  # its own stream: the others stay as without spread
    apr_z = _ar1(spread.standard_normal((n, 1)), sigma_correlation)
    rpr_z = _ar1(spread.standard_normal((n - 1, 1)), sigma_correlation)
    apr_std = np.repeat(apr_sigma, 3) * np.exp(heteroscedastic * apr_z)
    rpr_std = np.repeat(rpr_sigma, 3) * np.exp(heteroscedastic * rpr_z)
    apr_pose = gt_pose + apr_std * _ar1(rng.standard_normal((n, 6)), apr_correlation)
    outliers = rng.random(n) < outlier_rate
    direction = rng.standard_normal((n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    distance = rng.uniform(*outlier_distance, size=n)
    apr_pose[outliers, :3] = gt_pose[outliers, :3] + (direction * distance[:, None])[outliers]
    relative = se3.to_pose_vector(_se3.inverse(poses[:-1]) @ poses[1:])
    rpr_pose = relative + rpr_std * _ar1(rng.standard_normal((n - 1, 6)), rpr_correlation)

    def log_variances(std):
        return 2.0 * np.log(std[:, [0, 3]] if log_var == "block" else std)

    apr_valid = np.zeros(n, bool)
    apr_valid[:: int(apr_every)] = True
    return Predictions(
        timestamps=timestamps,
        apr_pose=apr_pose,
        apr_log_var=log_variances(apr_std),
        rpr_pose=rpr_pose,
        rpr_log_var=log_variances(rpr_std),
        apr_valid=apr_valid,
        gt_pose=gt_pose,
        source="simulated predictions",
    )
