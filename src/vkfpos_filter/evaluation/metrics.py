"""Localization metrics: the papers' errors, evo's APE/RPE, and filter consistency.

Correspondence with evo (``evo_ape`` / ``evo_rpe``, same inputs, same numbers):

- :func:`translation_errors` is evo's APE with ``--pose_relation trans_part``;
- :func:`rotation_errors` is evo's APE with ``--pose_relation angle_deg``, the
  angle of ``R_est^T R_true`` in degrees (the papers' ``2 arccos |<q, q'>|``);
- :func:`ate` with ``align="se3"`` / ``"sim3"`` is ``evo_ape -a`` / ``-as``
  (Umeyama alignment of the estimate onto the reference; ``n_align`` is
  ``--n_to_align``), and its RMSE is evo's ``rmse``;
- :func:`rpe` is ``evo_rpe`` with ``--delta N --delta_unit f`` (frames) or
  ``--delta_unit m`` (metres travelled on the reference), consecutive pairs
  (no ``--all_pairs``), relation ``trans_part`` and ``angle_deg``.
"""

from __future__ import annotations

import numpy as np

from .. import _chi2
from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from ..lie import _se3, se3, so3
from ..lie._arrays import as_pose
from .thresholds import DEFAULT_THRESHOLDS, MEDIANS, MISSING_ERRORS, THRESHOLD_PRESETS

__all__ = [
    "translation_errors",
    "rotation_errors",
    "summarize",
    "success_rates",
    "median",
    "parse_thresholds",
    "DEFAULT_THRESHOLDS",
    "THRESHOLD_PRESETS",
    "MISSING_ERRORS",
    "MEDIANS",
    "umeyama",
    "align",
    "alignment",
    "apply_alignment",
    "ate",
    "rpe_pairs",
    "rpe",
    "nees",
    "calibration_summary",
    "nis_summary",
]


def median(values: np.ndarray, kind: str = "numpy") -> float:
    """The median of a 1-D array: numpy's, or ``"upper"``: ``sorted(values)[N // 2]``."""
    if kind not in MEDIANS:
        raise InputError(f"unknown median {kind!r}; choose one of {', '.join(MEDIANS)}")
    values = np.asarray(values, dtype=np.float64).ravel()
    return float(np.sort(values)[len(values) // 2]) if kind == "upper" else float(np.median(values))


def parse_thresholds(text: str) -> tuple[tuple, bool]:
    """``--thresholds``: a preset's name (:data:`THRESHOLD_PRESETS`) or a list ``"0.05,5;0.1,10"`` of
    (metres, degrees); returns the pairs and whether they compare strictly (the presets do)."""
    if text in THRESHOLD_PRESETS:
        return THRESHOLD_PRESETS[text], True
    try:
        pairs = tuple(tuple(float(x) for x in item.split(",")) for item in text.split(";") if item.strip())
    except ValueError:
        pairs = ()
    if not pairs or any(len(p) != 2 or not all(np.isfinite(p)) or min(p) <= 0 for p in pairs):
        raise InputError(f"--thresholds {text!r}: expected {', '.join(THRESHOLD_PRESETS)} or a list of positive "
                         "metres,degrees pairs such as '0.05,5;0.1,10'")  # fmt: skip
    return pairs, False


def _pairs(T_est: np.ndarray, T_true: np.ndarray) -> tuple[FloatArray, FloatArray]:
    T_est, T_true = as_pose(T_est, "T_est", 1e-3), as_pose(T_true, "T_true", 1e-3)
    if T_est.shape != T_true.shape:
        raise InputError(f"estimate and reference must have the same shape, got {T_est.shape} and {T_true.shape}")
    return T_est, T_true


def translation_errors(T_est: np.ndarray, T_true: np.ndarray) -> FloatArray:
    """||t_est - t_true|| in metres; (..., 4, 4) pairs -> (...)."""
    T_est, T_true = _pairs(T_est, T_true)
    return np.linalg.norm(T_est[..., :3, 3] - T_true[..., :3, 3], axis=-1)


def rotation_errors(T_est: np.ndarray, T_true: np.ndarray) -> FloatArray:
    """Angle of R_est^T R_true in degrees (= 2 arccos|<q_est, q_true>|); (..., 4, 4) pairs -> (...)."""
    T_est, T_true = _pairs(T_est, T_true)
    R = np.swapaxes(T_est[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    return np.rad2deg(so3.angle(so3.project(R)))


def summarize(errors: np.ndarray, percentiles: tuple[float, ...] = (50, 90, 95, 99)) -> dict[str, float]:
    """Median, mean, RMSE, max, min, std and percentiles of a 1-D error array."""
    e = np.asarray(errors, dtype=np.float64).ravel()
    if e.size == 0:
        raise InputError("cannot summarize an empty set of errors")
    summary = {
        "median": float(np.median(e)),
        "mean": float(np.mean(e)),
        "rmse": float(np.sqrt(np.mean(e * e))),
        "max": float(np.max(e)),
        "min": float(np.min(e)),
        "std": float(np.std(e)),
    }
    summary.update({f"p{p:g}": float(np.percentile(e, p)) for p in percentiles})
    return summary


def success_rates(
    translation_m: np.ndarray, rotation_deg: np.ndarray, thresholds: tuple = DEFAULT_THRESHOLDS, *,
    strict: bool = False,
) -> dict[str, float]:  # fmt: skip
    """Share of frames with both errors within each (metres, degrees) threshold (``<=``; ``<`` where
    ``strict``, as the benchmarks compare).

    Returns
    -------
    dict
        ``{"0.25m,2deg": fraction, ...}``.
    """
    t, r = np.asarray(translation_m), np.asarray(rotation_deg)
    within = np.less if strict else np.less_equal
    return {f"{m:g}m,{d:g}deg": float(np.mean(within(t, m) & within(r, d))) for m, d in thresholds}


def umeyama(
    source: np.ndarray, target: np.ndarray, *, with_scale: bool = False
) -> tuple[FloatArray, FloatArray, float]:
    """Similarity (R, t, s) minimizing sum ||target - (s R source + t)||^2 (Umeyama 1991).

    Parameters
    ----------
    source, target : ndarray of shape (N, 3)
    with_scale : bool
        Estimate s (Sim(3)); otherwise s = 1 (SE(3)).

    Returns
    -------
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
    s : float
    """
    x, y = np.asarray(source, float), np.asarray(target, float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise InputError(f"alignment needs two (N, 3) point sets of one shape, got {x.shape} and {y.shape}")
    if len(x) < 3:
        raise InputError(f"alignment needs at least 3 matched positions, got {len(x)}")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    var_x = np.mean(np.sum((x - mu_x) ** 2, axis=1))  # Eq. (36)
    if with_scale and not var_x > 0.0:
        raise InputError(f"a Sim(3) alignment needs the estimate's positions to spread; all {len(x)} are one point")
    Sigma = (y - mu_y).T @ (x - mu_x) / len(x)  # Eq. (38)
    U, D, Vt = np.linalg.svd(Sigma)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:  # Eq. (39)
        S[2, 2] = -1.0
    R = U @ S @ Vt  # Eq. (40)
    s = float(np.trace(np.diag(D) @ S) / var_x) if with_scale else 1.0  # Eq. (42)
    t = mu_y - s * R @ mu_x  # Eq. (41)
    return R, t, s


def alignment(
    T_est: np.ndarray, T_true: np.ndarray, method: str = "se3", *, n_align: int | None = None
) -> tuple[FloatArray, FloatArray, float]:
    """The similarity (R (3, 3), t (3,), s) that :func:`align` applies: p -> s R p + t (identity for "none")."""
    if method not in ("none", "se3", "sim3"):
        raise InputError(f"alignment must be 'none', 'se3' or 'sim3', got {method!r}")
    T_est, T_true = _pairs(T_est, T_true)
    if method == "none":
        return np.eye(3), np.zeros(3), 1.0
    n = len(T_est) if n_align is None else int(n_align)
    return umeyama(T_est[:n, :3, 3], T_true[:n, :3, 3], with_scale=(method == "sim3"))


def apply_alignment(T_est: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> FloatArray:
    """Poses (N, 4, 4) moved by the similarity p -> s R p + t (rotations by R)."""
    aligned = np.array(T_est, dtype=float, copy=True)
    aligned[:, :3, :3] = R @ aligned[:, :3, :3]
    aligned[:, :3, 3] = s * aligned[:, :3, 3] @ R.T + t
    return aligned


def align(T_est: np.ndarray, T_true: np.ndarray, method: str = "se3", *, n_align: int | None = None) -> FloatArray:
    """Align an estimated trajectory onto the reference: (N, 4, 4) -> (N, 4, 4).

    Parameters
    ----------
    method : {"none", "se3", "sim3"}
    n_align : int, optional
        Use only the first n poses to estimate the alignment (evo's ``--n_to_align``).
    """
    return apply_alignment(T_est, *alignment(T_est, T_true, method, n_align=n_align))


def ate(T_est: np.ndarray, T_true: np.ndarray, align_method: str = "none", *, n_align: int | None = None) -> float:
    """Absolute trajectory error: RMSE (m) of the translation errors after alignment."""
    aligned = align(T_est, T_true, align_method, n_align=n_align)
    e = translation_errors(aligned, T_true)
    return float(np.sqrt(np.mean(e * e)))


def rpe_pairs(T_true: np.ndarray, delta: float, unit: str = "frames") -> np.ndarray:
    """Index pairs (i, j) for the RPE, chosen on the reference as evo does.

    ``unit="frames"``: i = 0, delta, 2 delta, ... and j = i + delta.
    ``unit="m"``: the frames where the path travelled since the previous one
    reaches ``delta`` metres, paired consecutively.
    """
    T_true = np.asarray(T_true)
    n = len(T_true)
    if unit == "frames":
        delta = int(delta)
        if delta < 1:
            raise InputError(f"RPE delta must be >= 1 frame, got {delta}")
        ids = np.arange(0, n, delta)
    elif unit == "m":
        if not delta > 0:
            raise InputError(f"RPE delta must be > 0 m, got {delta}")
        steps = np.linalg.norm(np.diff(T_true[:, :3, 3], axis=0), axis=1)
        chosen, path = [], 0.0
        for i, step in enumerate(np.concatenate(([0.0], steps))):
            path += step
            if path >= delta:
                chosen.append(i)
                path = 0.0
        ids = np.array(chosen, dtype=int)
    else:
        raise InputError(f"RPE unit must be 'frames' or 'm', got {unit!r}")
    pairs = np.column_stack((ids[:-1], ids[1:])) if len(ids) > 1 else np.zeros((0, 2), int)
    if len(pairs) == 0:
        raise InputError(f"RPE delta {delta} {unit} leaves no pair among {n} poses; use a smaller delta")
    return pairs


def rpe(T_est: np.ndarray, T_true: np.ndarray, delta: float = 1, unit: str = "frames") -> tuple[FloatArray, FloatArray]:
    """Relative pose errors of pairs: E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j), P estimate, Q reference.

    Returns
    -------
    translation_m : ndarray of shape (M,)
        ||t(E)||.
    rotation_deg : ndarray of shape (M,)
        Angle of R(E) in degrees.
    """
    T_est, T_true = _pairs(T_est, T_true)
    i, j = rpe_pairs(T_true, delta, unit).T
    relative_true = _se3.inverse(T_true[i]) @ T_true[j]
    relative_est = _se3.inverse(T_est[i]) @ T_est[j]
    E = _se3.inverse(relative_true) @ relative_est
    return np.linalg.norm(E[:, :3, 3], axis=1), np.rad2deg(so3.angle(so3.project(E[:, :3, :3])))


def nees(T_est: np.ndarray, covs: np.ndarray, T_true: np.ndarray) -> FloatArray:
    """Normalized estimation error squared e^T P^-1 e with e = Log(T_est^-1 T_true).

    Parameters
    ----------
    T_est : ndarray of shape (..., 4, 4)
    covs : ndarray of shape (..., 6, 6)
        Covariances in the right tangent at ``T_est`` (rho, theta).
    T_true : ndarray of shape (..., 4, 4)

    Returns
    -------
    ndarray of shape (...)
        Chi-square with 6 dof for a consistent estimator.
    """
    e = se3.minus(T_true, T_est)
    C: FloatArray = np.asarray(covs, dtype=np.float64)
    weighted: np.ndarray = np.linalg.solve(C, e[..., None])[..., 0]
    return np.sum(e * weighted, axis=-1)  # e^T C^-1 e


def calibration_summary(nees_values: np.ndarray, dof: int = 6) -> dict:
    """Mean NEES with its 95 % band, and the share of frames inside the 1/2/3-sigma regions.

    The k-sigma region of a dof-dimensional Gaussian holds the NEES values below the chi-square quantile
    of probability P(|N(0,1)| <= k). The band is that of the mean of independent chi-square(dof) values;
    a filter's errors are correlated from frame to frame, so it is a lower bound on the spread.

    Returns
    -------
    dict
        ``{"mean_nees": ..., "dof": dof, "band": [lo, hi], "consistent": lo <= mean <= hi,
        "regions": {"1sigma": {"observed": .., "ideal": ..}, ...}}``
    """
    values = np.asarray(nees_values, dtype=np.float64).ravel()
    regions = {}
    for k in (1, 2, 3):
        ideal = _chi2.inside_k_sigma(k)
        regions[f"{k}sigma"] = {"observed": float(np.mean(values <= _chi2.ppf(ideal, dof))), "ideal": ideal}
    mean = float(np.mean(values))
    lo, hi = _chi2.mean_band(len(values), dof)
    return {"mean_nees": mean, "dof": dof, "band": [lo, hi], "consistent": bool(lo <= mean <= hi), "regions": regions}


def nis_summary(nis: ArrayLike | None, accepted: ArrayLike | None, dof: int = 6) -> dict:
    """Mean NIS of the accepted APR updates with its 95 % band (the filter's own consistency check,
    without ground truth): ``{"mean_nis", "updates", "dof", "band", "consistent"}`` (NaN mean and no band
    without updates, or for a trajectory that is not a filter's: None)."""
    values = np.zeros(0)
    if nis is not None and accepted is not None:
        values = np.asarray(nis, dtype=np.float64)
        values = values[np.asarray(accepted, bool) & np.isfinite(values)]
    if not len(values):
        return {"mean_nis": float("nan"), "updates": 0, "dof": dof, "band": None, "consistent": None}
    mean = float(np.mean(values))
    lo, hi = _chi2.mean_band(len(values), dof)
    return {
        "mean_nis": mean,
        "updates": int(len(values)),
        "dof": dof,
        "band": [lo, hi],
        "consistent": bool(lo <= mean <= hi),
    }
