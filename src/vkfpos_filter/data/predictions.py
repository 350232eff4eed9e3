"""The predictions file: the interchange format between networks and filter.

A ``.npz`` archive with these keys (N frames):

=================  ====================  ===============================================
key                shape                 meaning
=================  ====================  ===============================================
``timestamps``     (N,) float64          seconds, strictly increasing
``apr_pose``       (N, 6)                pose vector (t [m], phi [rad]) of T_wc
``apr_log_var``    (N, 2) or (N, 6)      log-variance per block (t, phi) or per axis; optional
``rpr_pose``       (N-1, 6), optional    pose vector of T_i^-1 T_{i+1}; without it (an APR alone)
                                         the filter uses a constant-velocity motion prior
``rpr_log_var``    (N-1, 2) or (N-1, 6)  as above; optional
``apr_valid``      (N,) bool, optional   False where a frame has no absolute measurement
``rpr_valid``      (N-1,) bool, optional False where a step has no relative pose (geometry failed, no readable pair)
``rpr_cov``        (N-1, 6, 6), optional the RPR's full covariance in the pose-vector chart (the geometric
                                         RPR's); its diagonal is ``rpr_log_var``'s, which the filter takes
``gt_pose``        (N, 6), optional      ground-truth pose vectors, for evaluation
``format_version`` () int                2 (written; a file without it is version 1)
=================  ====================  ===============================================

Where ``apr_valid`` is False the APR rows are ignored and may be NaN; where ``rpr_valid`` is False the
RPR rows (``rpr_cov``'s too) are written as NaN (so that a reader that knows no ``rpr_valid`` refuses them
rather than filters a placeholder) and the filter bridges the step
(:func:`vkfpos_filter.fusion.bridging.bridged_motion`). Rotation vectors are charts of rotations: one of angle above
pi is read as the equal rotation's of angle at most pi (:func:`wrap_rotation`), as the chart's Jacobian is
singular at 2 pi. Translations must lie within
:data:`MAX_TRANSLATION` of the origin on each axis, rotation angles within :data:`MAX_ANGLE`, and
log-variances within :data:`LOG_VAR_RANGE`. A network without a variance output (PoseNet, MapNet,
AtLoc as exported) leaves its log-variance out; the filter then learns the noise
(``noise="adaptive"``) from :data:`PRIOR_LOG_VAR`.
"""

from __future__ import annotations

import contextvars
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from .._files import as_path, atomic_savez, npz_array, open_npz
from ..errors import FileFormatError, InputError
from ..lie import se3
from .trajectory import time_span

if TYPE_CHECKING:
    from .._typing import FloatArray, PathLike

__all__ = [
    "Predictions",
    "PredictionsBatch",
    "load_predictions",
    "save_predictions",
    "wrap_rotation",
    "log_var_bounds",
    "LOG_VAR_RANGE",
    "MAX_TRANSLATION",
    "MAX_ANGLE",
    "PRIOR_LOG_VAR",
    "FORMAT_VERSION",
]

#: Accepted log-variances per block, (low, high): translation std 45 um to 400 m, rotation std 45 urad
#: to pi (a wider rotation variance means nothing). Within these every input gives finite, symmetric
#: positive definite covariances in double precision (tests/fusion/test_fusion.py tries the corners).
#: The largest translation component (m) a pose vector may hold: beyond any map, far from float64's limits.
MAX_TRANSLATION = 1e8
#: The largest rotation-vector norm (rad) read (and wrapped into [0, pi]): beyond it the wrap loses precision.
MAX_ANGLE = 1e4
LOG_VAR_RANGE = {"translation": (-20.0, 12.0), "rotation": (-20.0, float(2.0 * np.log(np.pi)))}
#: Block log-variances (translation m^2, rotation rad^2) assumed where a prediction has none, a wide
#: start for the learned noise: APR 0.5 m and 10 deg, RPR 2 cm and 1 deg a frame.
PRIOR_LOG_VAR = {
    "apr": (2 * np.log(0.5), 2 * np.log(np.deg2rad(10.0))),
    "rpr": (2 * np.log(0.02), 2 * np.log(np.deg2rad(1.0))),
}
_REQUIRED = ("timestamps", "apr_pose")
_OPTIONAL = ("rpr_pose", "apr_log_var", "rpr_log_var", "apr_valid", "gt_pose", "rpr_valid", "rpr_cov")
#: The version :func:`save_predictions` writes; a file of a later one is refused.
FORMAT_VERSION = 2


@dataclass(repr=False)
class Predictions:
    """Absolute and relative pose predictions of one sequence (see the module table).

    Construct it directly from arrays (it validates itself) or with
    :func:`load_predictions`.
    """

    timestamps: np.ndarray
    apr_pose: np.ndarray
    apr_log_var: np.ndarray | None
    rpr_pose: np.ndarray | None
    rpr_log_var: np.ndarray | None
    apr_valid: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
    source: str = field(default="predictions", compare=False)
    rpr_valid: np.ndarray | None = None
    rpr_cov: np.ndarray | None = None

    def __post_init__(self):
        # a file's rows are named by the file; rows built or changed in code (dataclasses.replace) by the object
        _validate(self, self.source if _READING.get() else f"Predictions (source {self.source!r})")

    def __len__(self):
        return len(self.timestamps)

    def __repr__(self):
        keys = [k for k in ("rpr_pose", "apr_log_var", "rpr_log_var", "gt_pose") if getattr(self, k) is not None]
        valid = int(np.sum(self.apr_valid))
        return (
            f"Predictions({self.source!r}: {time_span(self.timestamps)}, {valid} with an APR; "
            f"{', '.join(keys) or 'APR poses only'})"
        )

    @property
    def has_rpr(self):
        """Whether the predictions hold relative poses (else: an APR alone)."""
        return self.rpr_pose is not None

    @property
    def has_variances(self):
        """Whether the networks there are reported log-variances."""
        return self.apr_log_var is not None and (self.rpr_log_var is not None or not self.has_rpr)

    def log_var(self, network: str) -> FloatArray:
        """The log-variances of "apr" or "rpr", or :data:`PRIOR_LOG_VAR` on every row where it has none."""
        value = getattr(self, f"{network}_log_var")
        if value is not None:
            return value
        rows = len(self) if network == "apr" else len(self) - 1
        return np.tile(PRIOR_LOG_VAR[network], (rows, 1))

    @property
    def rpr_T(self):
        """RPR relative poses T_i^-1 T_{i+1}, (N-1, 4, 4), or None (an APR alone)."""
        return None if self.rpr_pose is None else se3.from_pose_vector(self.rpr_pose)

    @property
    def gt_T(self):
        """Ground-truth poses (N, 4, 4), or None."""
        return None if self.gt_pose is None else se3.from_pose_vector(self.gt_pose)

    @property
    def all_rpr_valid(self) -> bool:
        """Whether every step has its relative pose (none to bridge)."""
        return self.rpr_valid is None or bool(self.rpr_valid.all())

    def head(self, n: int) -> Predictions:
        """The first n frames (copies), with the n - 1 steps between them."""
        frames = {"timestamps": n, "apr_pose": n, "apr_log_var": n, "apr_valid": n, "gt_pose": n}
        steps = {"rpr_pose": n - 1, "rpr_log_var": n - 1, "rpr_valid": n - 1, "rpr_cov": n - 1}
        cut: dict[str, Any] = {key: None if getattr(self, key) is None else getattr(self, key)[:rows].copy()
                               for key, rows in {**frames, **steps}.items()}  # fmt: skip
        return dataclasses.replace(self, **cut)

    def to_dict(self) -> dict[str, np.ndarray]:
        """The arrays under their file keys (optional keys only when present; RPR rows NaN where
        ``rpr_valid`` is False)."""
        arrays = {key: getattr(self, key) for key in _REQUIRED + ("apr_valid",)}
        for key in ("rpr_pose", "apr_log_var", "rpr_log_var", "gt_pose", "rpr_cov"):
            if getattr(self, key) is not None:
                arrays[key] = getattr(self, key)
        if self.rpr_valid is not None:
            arrays["rpr_valid"] = self.rpr_valid
            for key in ("rpr_pose", "rpr_log_var", "rpr_cov"):
                if key in arrays:
                    valid = self.rpr_valid.reshape((-1,) + (1,) * (arrays[key].ndim - 1))
                    arrays[key] = np.where(valid, arrays[key], np.nan)
        return arrays


#: One Predictions, or a list of equally long ones (a batch).
PredictionsBatch = Union[Predictions, Sequence[Predictions]]  # noqa: UP007  (a runtime alias for Python 3.10)


#: Whether the Predictions being checked are a file's rows being read (then the file is named).
_READING: contextvars.ContextVar[bool] = contextvars.ContextVar("predictions_reading", default=False)


def _fail(source, key, message):
    raise FileFormatError(f"{source}: `{key}` {message}")


def _other_than_bits(values):
    """What makes flags not flags: the dtype, or the first value other than 0 and 1 and its index."""
    values = np.asarray(values)
    if values.dtype.kind not in "biuf":
        return f"dtype {values.dtype}"
    k = int(np.flatnonzero(~np.isin(values, (0, 1)))[0])
    return f"{values[k].item()!r} at index {k} (dtype {values.dtype})"


def _first_bad_row(mask):
    rows = np.flatnonzero(mask.reshape(len(mask), -1).any(axis=1) if mask.ndim > 1 else mask)
    return int(rows[0])


def _check_array(source, key, value, shape, rows_required=None):
    """Convert to float64 and check the shape; NaN/inf is checked on ``rows_required``."""
    if value is None or isinstance(value, str | bytes):
        _fail(source, key, f"must be an array of real numbers, got {type(value).__name__}")
    try:
        kind = np.asarray(value).dtype.kind
    except ValueError:  # a ragged nesting of lists
        _fail(source, key, "is ragged: its rows differ in length")
    if kind not in "biuf":
        _fail(source, key, f"must hold real numbers, got dtype {np.asarray(value).dtype}")
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != len(shape) or any(s is not None and a != s for a, s in zip(array.shape, shape, strict=True)):
        expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        _fail(source, key, f"has shape {array.shape}, expected {expected}")
    bad = ~np.isfinite(array)
    if rows_required is not None:
        bad &= rows_required.reshape((-1,) + (1,) * (array.ndim - 1))
    if bad.any():
        _fail(source, key, f"is NaN or inf at frame {_first_bad_row(bad)}")
    return array


def _check_magnitudes(source, key, pose, rows_required):
    far = (np.abs(pose[:, :3]) > MAX_TRANSLATION) & rows_required[:, None]
    if far.any():
        k = _first_bad_row(far)
        _fail(source, key, f"has translation {pose[k, :3]} m at frame {k}, beyond {MAX_TRANSLATION:g} m on an axis")
    with np.errstate(over="ignore"):  # a norm of huge entries is inf: refused below
        angles = np.linalg.norm(pose[:, 3:], axis=1)
    wound = (angles > MAX_ANGLE) & rows_required
    if wound.any():
        k = _first_bad_row(wound)
        _fail(source, key, f"has a rotation vector of norm {angles[k]:.4g} rad at frame {k}, beyond {MAX_ANGLE:g} rad")
    return pose


def wrap_rotation(pose: np.ndarray) -> FloatArray:
    """Pose vectors (..., 6) with rotation vectors of angle above pi replaced by the equal rotation's of
    angle in [0, pi] (``phi (1 - 2 pi k / |phi|)``; the chart's Jacobian is singular at 2 pi); a copy
    where anything changes, the array itself otherwise."""
    phi = pose[..., 3:]
    with np.errstate(over="ignore", invalid="ignore"):  # rows without an APR may hold anything
        angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    if not np.any(angle > np.pi):
        return pose
    wrapped = np.remainder(angle + np.pi, 2.0 * np.pi) - np.pi  # in [-pi, pi)
    out = pose.copy()
    out[..., 3:] = np.where(angle > np.pi, phi * (wrapped / np.where(angle > 0, angle, 1.0)), phi)
    return out


def _validate(p, source):
    t = _check_array(source, "timestamps", p.timestamps, (None,))
    n = len(t)
    if n == 0:
        _fail(source, "timestamps", "is empty, expected at least one frame")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        before, after = float(t[k - 1]), float(t[k])
        _fail(source, "timestamps", f"is not strictly increasing at frame {k} ({before!r} then {after!r})")
    if p.apr_valid is None:
        valid = np.ones(n, bool)
    else:
        valid = np.asarray(p.apr_valid)
        if valid.shape != (n,):
            _fail(source, "apr_valid", f"has shape {valid.shape}, expected ({n},)")
        if valid.dtype != bool:
            if not np.all(np.isin(valid, (0, 1))):
                _fail(source, "apr_valid", f"must be boolean (or 0 and 1), got {_other_than_bits(valid)}")
            valid = valid.astype(bool)
    if not valid.any():
        _fail(source, "apr_valid", "is False on every frame: at least one absolute measurement is needed")
    p.timestamps = t
    p.apr_valid = valid
    if p.rpr_pose is None and p.rpr_log_var is not None:
        _fail(source, "rpr_log_var", "is given without `rpr_pose`")
    steps = _rpr_valid(p, source, n)
    every = np.ones(n, bool)
    for key, rows, required in (("apr_pose", n, valid), ("rpr_pose", n - 1, steps), ("gt_pose", n, every)):
        if getattr(p, key) is not None:
            pose = _check_array(source, key, getattr(p, key), (rows, 6), required)
            pose = _check_magnitudes(source, key, pose, required)
            setattr(p, key, wrap_rotation(pose))
    for key, rows, required in (("apr_log_var", n, valid), ("rpr_log_var", n - 1, steps)):
        if getattr(p, key) is None:
            continue
        value = np.asarray(getattr(p, key))
        width = value.shape[-1] if value.ndim == 2 else None
        if width not in (2, 6):
            _fail(source, key, f"has shape {value.shape}, expected ({rows}, 2) per block or ({rows}, 6) per axis")
        array = _check_array(source, key, value, (rows, width), required)
        low, high = log_var_bounds(width)
        outside = ((array < low) | (array > high)) & required[:, None]
        if outside.any():
            k = _first_bad_row(outside)
            i = int(np.flatnonzero(outside[k])[0])
            block = "translation" if i < width // 2 else "rotation"
            _fail(
                source,
                key,
                f"is {array[k, i]:.4g} at frame {k}, outside the range [{low[i]:.4g}, {high[i]:.4g}] of a {block} "
                "log-variance",
            )
        setattr(p, key, array)
    if p.rpr_cov is not None:
        p.rpr_cov = _rpr_cov(p, source, n, steps)


def _rpr_cov(p, source, n, steps):
    """``rpr_cov`` checked: of the steps, finite where required, symmetric positive definite, its diagonal
    that of ``rpr_log_var`` (per axis, within :data:`LOG_VAR_RANGE`)."""
    if p.rpr_pose is None or p.rpr_log_var is None or p.rpr_log_var.shape[-1] != 6:
        _fail(source, "rpr_cov", "needs `rpr_pose` and a per-axis `rpr_log_var` (N-1, 6), its diagonal's logarithm")
    cov = _check_array(source, "rpr_cov", p.rpr_cov, (n - 1, 6, 6), steps)
    rows = np.flatnonzero(steps)
    C = cov[rows]
    asymmetric = np.abs(C - np.swapaxes(C, 1, 2)).max(axis=(1, 2)) > 1e-9 * np.abs(C).max(axis=(1, 2))
    if asymmetric.any():
        _fail(source, "rpr_cov", f"is not symmetric at step {rows[_first_bad_row(asymmetric)]}")
    definite = np.linalg.eigvalsh(C)[:, 0] > 0 if len(C) else np.ones(0, bool)
    if not definite.all():
        _fail(source, "rpr_cov", f"is not positive definite at step {rows[_first_bad_row(~definite)]}")
    diagonal = np.clip(np.log(np.diagonal(C, axis1=1, axis2=2)), *log_var_bounds(6))
    differs = np.abs(diagonal - p.rpr_log_var[rows]).max(axis=1) > 1e-6 if len(C) else np.ones(0, bool)
    if differs.any():
        _fail(source, "rpr_cov", f"has a diagonal whose logarithm is not `rpr_log_var` at step "
                                 f"{rows[_first_bad_row(differs)]} (the filter takes `rpr_log_var`)")  # fmt: skip
    return cov


def _rpr_valid(p, source, n):
    """The steps (N-1,) whose relative pose is required: ``rpr_valid`` checked (and stored as bool), or
    every step."""
    if p.rpr_valid is None:
        return np.ones(max(n - 1, 0), bool)
    if p.rpr_pose is None:
        _fail(source, "rpr_valid", "is given without `rpr_pose`")
    steps = np.asarray(p.rpr_valid)
    if steps.shape != (n - 1,):
        _fail(source, "rpr_valid", f"has shape {steps.shape}, expected ({n - 1},)")
    if steps.dtype != bool:
        if not np.all(np.isin(steps, (0, 1))):
            _fail(source, "rpr_valid", f"must be boolean (or 0 and 1), got {_other_than_bits(steps)}")
        steps = steps.astype(bool)
    p.rpr_valid = steps
    return steps


def log_var_bounds(width: int) -> tuple[FloatArray, FloatArray]:
    """The (low, high) bounds (width,) each of block (2) or per-axis (6) log-variances (LOG_VAR_RANGE)."""
    per_block = np.array([LOG_VAR_RANGE["translation"], LOG_VAR_RANGE["rotation"]])
    bounds = np.repeat(per_block, width // 2, axis=0)
    return bounds[:, 0], bounds[:, 1]


def load_predictions(path: PathLike) -> Predictions:
    """Read and validate a predictions ``.npz`` file.

    Raises
    ------
    FileFormatError
        Naming the file, the key, the frame and what was expected.
    """
    path = as_path(path, "path")
    with open_npz(path, f"the predictions keys {', '.join(_REQUIRED)}") as archive:
        missing = [key for key in _REQUIRED if key not in archive.files]
        if missing:
            raise FileFormatError(
                f"{path}: missing key(s) {', '.join(missing)}; a predictions file needs {', '.join(_REQUIRED)}"
            )
        version = int(npz_array(archive, "format_version", path, "iu")) if "format_version" in archive.files else 1
        if version > FORMAT_VERSION:
            raise FileFormatError(f"{path}: `format_version` {version}: written by a later vkfpos_filter (this one "
                                  f"reads up to {FORMAT_VERSION}); upgrade it")  # fmt: skip
        arrays = {key: npz_array(archive, key, path) if key in archive.files else None for key in _REQUIRED + _OPTIONAL}
    token = _READING.set(True)
    try:
        return Predictions(**arrays, source=str(path))  # type: ignore[arg-type]  # None where absent: checked there
    finally:
        _READING.reset(token)


def save_predictions(path: PathLike, predictions: Predictions) -> None:
    """Write a :class:`Predictions` atomically (temporary file, then rename), with ``format_version``."""
    if not isinstance(predictions, Predictions):
        raise InputError(f"`predictions` must be a Predictions, got {type(predictions).__name__}")
    atomic_savez(as_path(path, "path"), {**predictions.to_dict(), "format_version": np.array(FORMAT_VERSION)})
