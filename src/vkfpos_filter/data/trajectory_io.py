"""Trajectory files: TUM, KITTI, EuRoC, CSV with a header, and the library's .npz.

=========  ===================================================================
format     content
=========  ===================================================================
``tum``    ``timestamp tx ty tz qx qy qz qw`` per line (quaternion xyzw), ``#``
           comments
``kitti``  12 numbers per line: the row-major 3x4 matrix [R | t] of T_wc; no
           timestamps (frame index, or a times file with one number a line)
``euroc``  EuRoC ground truth CSV: ``#timestamp [ns], p_x, p_y, p_z, q_w, q_x,
           q_y, q_z, ...`` (quaternion wxyz, further columns ignored)
``csv``    a header naming the columns ``timestamp``, ``tx ty tz`` (or
           ``x y z``) and ``qx qy qz qw``, in any order, comma separated
``npz``    keys ``timestamps``, ``pose`` (N, 4, 4) and optionally ``cov``,
           ``nis``, ``accepted`` (as ``vkfpos filter --save-npz`` writes)
=========  ===================================================================

Poses are T_wc in metres. Quaternions whose norm is within 1e-3 of one and
rotation matrices orthonormal to 1e-3 (text files round them) are normalized or
projected to the nearest rotation; anything further off is an error naming the
file and line.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._files import as_path, atomic_open, npz_array, open_npz, read_lines
from ..errors import FileFormatError, InputError
from ..lie import _se3, se3, so3
from .predictions import MAX_TRANSLATION
from .trajectory import Trajectory

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = ["read_trajectory", "write_trajectory", "output_format", "detect_format", "associate", "FORMATS",
           "OUTPUT_EXTENSIONS"]  # fmt: skip

log = logging.getLogger(__name__)

FORMATS = ("tum", "kitti", "euroc", "csv", "npz")
_EUROC_HEADER = (
    "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_R_w [], q_RS_R_x [], q_RS_R_y [], q_RS_R_z []\n"
)
#: Tolerance on quaternion norms and rotation orthonormality in text files.
TEXT_TOL = 1e-3


def _data_lines(path):
    """(line number, text) of the lines that are neither empty nor comments."""
    for number, line in enumerate(read_lines(path), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith(("#", "%", "//")):
            yield number, stripped


def _split(line):
    return line.replace(",", " ").split()


def detect_format(path: PathLike) -> str:
    """Guess the format from the extension, then from the content."""
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix in ("npz", "tum", "kitti"):
        return suffix
    with open(path, "rb") as file:
        head = file.read(4096)
    if head.startswith(b"PK"):
        return "npz"
    if b"\0" in head:
        raise FileFormatError(f"{path}: cannot detect the trajectory format of a binary file")
    text = head.decode("utf-8-sig", errors="replace")  # the first 4096 bytes may end inside a character
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    if first.startswith("#timestamp") or "p_RS_R" in first or "[ns]" in first:
        return "euroc"
    if suffix == "csv" and first and not first.startswith("#") and any(c.isalpha() for c in first):
        return "csv"
    for number, line in _data_lines(path):
        columns = len(_split(line))
        if columns == 8:
            return "tum"
        if columns == 12:
            return "kitti"
        raise FileFormatError(
            f"{path}:{number}: cannot detect the format from {columns} columns; expected 8 (TUM: "
            f"timestamp tx ty tz qx qy qz qw) or 12 (KITTI: row-major 3x4); pass the format explicitly"
        )
    raise FileFormatError(f"{path}: no data lines, cannot detect the trajectory format")


def _parse_rows(path, columns, description, min_columns=None):
    numbers, lines = [], []
    for number, line in _data_lines(path):
        fields = _split(line)
        if (min_columns is None and len(fields) != columns) or (min_columns is not None and len(fields) < min_columns):
            want = f"{columns}" if min_columns is None else f"at least {min_columns}"
            raise FileFormatError(f"{path}:{number}: expected {want} columns ({description}), got {len(fields)}")
        try:
            row = [float(x) for x in fields[: columns if min_columns is None else min_columns]]
        except ValueError as error:
            raise FileFormatError(f"{path}:{number}: not a number ({error}); expected {description}") from error
        if not np.all(np.isfinite(row)):
            raise FileFormatError(f"{path}:{number}: NaN or inf in {description}")
        numbers.append(row)
        lines.append(number)
    if not numbers:
        raise FileFormatError(f"{path}: no data lines; expected rows of {description}")
    return np.array(numbers), np.array(lines)


def _rotations_from_quaternions(path, q, lines, order):
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > TEXT_TOL
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FileFormatError(f"{path}:{lines[k]}: quaternion norm {norm[k]:.6g}, expected 1 (within {TEXT_TOL:g})")
    return so3.from_quaternion(q / norm[:, None], order=order)


def _checked_rotations(path, R, lines):
    gram = np.swapaxes(R, -1, -2) @ R - np.eye(3)
    bad = (np.abs(gram).max(axis=(1, 2)) > TEXT_TOL) | (np.linalg.det(R) <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FileFormatError(f"{path}:{lines[k]}: the 3x3 block is not a rotation matrix (orthonormal, det +1)")
    return so3.project(R)


def _checked_translations(path, t, lines=None):
    """The translations (N, 3), or a FileFormatError naming the first row beyond MAX_TRANSLATION (m), as
    the predictions file bounds them: beyond any map, and where errors and alignments overflow."""
    bad = np.abs(t).max(axis=1) > MAX_TRANSLATION
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        where = f"{path}:{lines[k]}:" if lines is not None else f"{path}: `pose` frame {k}:"
        raise FileFormatError(f"{where} translation {np.abs(t[k]).max():.6g} m, beyond {MAX_TRANSLATION:g} m")
    return t


def _check_increasing(path, timestamps, lines=None):
    """Timestamps must not decrease; repeated ones are kept (as evo reads them) with one warning.
    ``lines``: the file line of each row (text files), else rows are named as frames."""

    def where(k):
        return f"{path}:{lines[k]}:" if lines is not None else f"{path}: `timestamps` frame {k}:"

    steps = np.diff(timestamps)
    if np.any(steps < 0):
        k = int(np.flatnonzero(steps < 0)[0]) + 1
        raise FileFormatError(
            f"{where(k)} timestamp {float(timestamps[k])!r} is before the previous {float(timestamps[k - 1])!r}"
        )
    repeated = np.flatnonzero(steps == 0)
    if len(repeated):
        k = int(repeated[0]) + 1
        log.warning(
            "%s %d repeated timestamps (the first: %r); all rows kept, as evo reads them",
            where(k), len(repeated), float(timestamps[k]),
        )  # fmt: skip


def _read_tum(path):
    rows, lines = _parse_rows(path, 8, "timestamp tx ty tz qx qy qz qw")
    _check_increasing(path, rows[:, 0], lines)
    R = _rotations_from_quaternions(path, rows[:, 4:8], lines, "xyzw")
    return Trajectory(rows[:, 0], _se3.assemble(R, _checked_translations(path, rows[:, 1:4], lines)))


def _read_kitti(path, times):
    rows, lines = _parse_rows(path, 12, "row-major 3x4 matrix r11 r12 r13 tx r21 ... tz")
    M = rows.reshape(-1, 3, 4)
    R = _checked_rotations(path, M[:, :, :3], lines)
    if times is None:
        timestamps = np.arange(len(rows), dtype=np.float64)
    else:
        t_rows, t_lines = _parse_rows(times, 1, "one timestamp (s) a line")
        timestamps = t_rows[:, 0]
        if len(timestamps) != len(rows):
            raise FileFormatError(f"{times}: {len(timestamps)} timestamps for the {len(rows)} poses of {path}")
        _check_increasing(times, timestamps, t_lines)
    return Trajectory(timestamps, _se3.assemble(R, _checked_translations(path, M[:, :, 3], lines)))


def _read_euroc(path):
    rows, lines = _parse_rows(path, 8, "timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z", min_columns=8)
    timestamps = rows[:, 0] * 1e-9
    _check_increasing(path, timestamps, lines)
    R = _rotations_from_quaternions(path, rows[:, 4:8], lines, "wxyz")
    return Trajectory(timestamps, _se3.assemble(R, _checked_translations(path, rows[:, 1:4], lines)))


_CSV_NAMES = {
    "timestamp": ("timestamp", "time", "t", "stamp"),
    "tx": ("tx", "x", "p_x", "px"),
    "ty": ("ty", "y", "p_y", "py"),
    "tz": ("tz", "z", "p_z", "pz"),
    "qx": ("qx", "q_x"),
    "qy": ("qy", "q_y"),
    "qz": ("qz", "q_z"),
    "qw": ("qw", "q_w"),
}


def _read_csv(path):
    text_lines = read_lines(path)
    header_line = text_lines[0] if text_lines else ""
    header = [name.strip().lstrip("#").strip().lower() for name in header_line.split(",")]
    index = {}
    for key, aliases in _CSV_NAMES.items():
        found = [i for i, name in enumerate(header) if name in aliases]
        if not found:
            raise FileFormatError(
                f"{path}:1: the header lacks a column for {key} (accepted names: {', '.join(aliases)}); "
                f"expected columns timestamp, tx, ty, tz, qx, qy, qz, qw"
            )
        index[key] = found[0]
    rows, lines = [], []
    for number, line in enumerate(text_lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split(",")
        if len(fields) != len(header):
            raise FileFormatError(
                f"{path}:{number}: expected {len(header)} columns as in the header, got {len(fields)}"
            )
        try:
            rows.append([float(fields[index[key]]) for key in _CSV_NAMES])
        except ValueError as error:
            raise FileFormatError(f"{path}:{number}: not a number ({error})") from error
        lines.append(number)
    if not rows:
        raise FileFormatError(f"{path}: no data rows after the header")
    rows, lines = np.array(rows), np.array(lines)
    if not np.all(np.isfinite(rows)):
        k = int(np.flatnonzero(~np.isfinite(rows).all(axis=1))[0])
        raise FileFormatError(f"{path}:{lines[k]}: NaN or inf")
    _check_increasing(path, rows[:, 0], lines)
    R = _rotations_from_quaternions(path, rows[:, 4:8], lines, "xyzw")
    return Trajectory(rows[:, 0], _se3.assemble(R, _checked_translations(path, rows[:, 1:4], lines)))


def _not_covariance(covs):
    """Which of (N, 6, 6) matrices are not finite, symmetric and positive definite: bool (N,)."""
    finite = np.isfinite(covs).all(axis=(1, 2))
    safe = np.where(finite[:, None, None], covs, np.eye(6))
    scale = np.maximum(np.abs(safe).max(axis=(1, 2)), 1e-300)
    symmetric = np.abs(safe - np.swapaxes(safe, 1, 2)).max(axis=(1, 2)) <= 1e-9 * scale
    positive = np.linalg.eigvalsh(0.5 * (safe + np.swapaxes(safe, 1, 2)))[:, 0] > 0
    return ~(finite & symmetric & positive)


def _read_npz(path):
    with open_npz(path, "the trajectory keys timestamps and pose") as archive:
        for key in ("timestamps", "pose"):
            if key not in archive.files:
                raise FileFormatError(f"{path}: missing key `{key}`; expected timestamps (N,) and pose (N, 4, 4)")
        t, poses = (npz_array(archive, k, path, "iuf").astype(np.float64) for k in ("timestamps", "pose"))
        n = len(t)
        if t.ndim != 1 or poses.shape != (n, 4, 4):
            raise FileFormatError(
                f"{path}: expected timestamps (N,) and pose (N, 4, 4), got {t.shape} and {poses.shape}"
            )
        covs = npz_array(archive, "cov", path, "iuf").astype(np.float64) if "cov" in archive.files else None
        if covs is not None and covs.shape != (n, 6, 6):
            raise FileFormatError(f"{path}: `cov` has shape {covs.shape}, expected ({n}, 6, 6)")
        nis = npz_array(archive, "nis", path, "iuf").astype(np.float64) if "nis" in archive.files else None
        accepted = npz_array(archive, "accepted", path) if "accepted" in archive.files else None
    for key, value in (("nis", nis), ("accepted", accepted)):
        if value is not None and value.shape != (n,):
            raise FileFormatError(f"{path}: `{key}` has shape {value.shape}, expected ({n},) like `timestamps`")
    if accepted is not None:
        if accepted.dtype != bool and not np.isin(accepted, (0, 1)).all():
            raise FileFormatError(f"{path}: `accepted` must be boolean, got dtype {accepted.dtype}")
        accepted = accepted.astype(bool)
    if not np.isfinite(t).all():
        raise FileFormatError(f"{path}: `timestamps` is NaN or inf at frame {int(np.flatnonzero(~np.isfinite(t))[0])}")
    _check_increasing(path, t)
    valid = se3.is_valid(poses, TEXT_TOL)
    if valid.all():
        _checked_translations(path, poses[:, :3, 3])
    if not valid.all():
        raise FileFormatError(f"{path}: `pose` frame {int(np.flatnonzero(~valid)[0])} is not a rigid transform")
    if covs is not None:
        bad = _not_covariance(covs)
        if bad.any():
            raise FileFormatError(
                f"{path}: `cov` frame {int(np.flatnonzero(bad)[0])} is not a finite symmetric positive definite matrix"
            )
    return Trajectory(t, poses, covs, nis, accepted)


def read_trajectory(path: PathLike, format: str | None = None, *, times: PathLike | None = None) -> Trajectory:
    """Read a trajectory file.

    Parameters
    ----------
    path : str or Path
    format : {"tum", "kitti", "euroc", "csv", "npz"}, optional
        Detected from the extension and content when omitted.
    times : str or Path, optional
        KITTI only: a file of timestamps (s), one per pose.

    Returns
    -------
    Trajectory

    Raises
    ------
    FileFormatError
        Naming the file and line of the first malformed row.
    """
    path = as_path(path, "path")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such trajectory file")
    format = detect_format(path) if format is None else format
    if format not in FORMATS:
        raise InputError(f"unknown trajectory format {format!r}; choose one of {', '.join(FORMATS)}")
    if times is not None and format != "kitti":
        raise InputError("`times` applies to KITTI files only")
    if format == "kitti":
        trajectory = _read_kitti(path, times)
    else:
        trajectory = {"tum": _read_tum, "euroc": _read_euroc, "csv": _read_csv, "npz": _read_npz}[format](path)
    log.info("read %d poses from %s (%s)", len(trajectory), path, format)
    return trajectory


def _format_rows(rows, fmt):
    return "".join(" ".join(fmt % x for x in row) + "\n" for row in rows)


#: Output extensions -> trajectory formats (no extension, a device or a pipe: TUM).
OUTPUT_EXTENSIONS = {"": "tum", ".tum": "tum", ".txt": "tum", ".kitti": "kitti", ".euroc": "euroc", ".csv": "csv",
                     ".npz": "npz", ".bag": "bag", ".mcap": "bag"}  # fmt: skip


def output_format(path: PathLike, flag: str = "-o") -> str:
    """The trajectory format a file name asks for (OUTPUT_EXTENSIONS), or an InputError naming the file and
    ``flag`` where its extension names none: checked before any work, so that no file is written in one
    format under another's name."""
    path = as_path(path, flag)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_EXTENSIONS:
        raise InputError(f"{path} ({flag}): a trajectory is written as TUM (.tum, .txt), KITTI (.kitti), "
                         "EuRoC (.euroc), CSV (.csv), .npz (poses and covariances), a ROS 1 .bag or a ROS 2 .mcap "
                         "(PoseWithCovarianceStamped); give one of those extensions")  # fmt: skip
    return OUTPUT_EXTENSIONS[suffix]


def write_trajectory(path: PathLike, trajectory: Trajectory, format: str | None = None) -> None:
    """Write a trajectory atomically; format from the extension (.tum, .txt -> TUM) unless given.

    KITTI files hold no timestamps; EuRoC files are written with ns timestamps
    and the quaternion wxyz.
    """
    if not isinstance(trajectory, Trajectory):
        raise InputError(f"`trajectory` must be a Trajectory, got {type(trajectory).__name__}")
    path = as_path(path, "path")
    if format is None:
        suffix = path.suffix.lower()
        format = OUTPUT_EXTENSIONS.get(suffix, suffix.lstrip("."))
    if format == "bag":
        from .pose_bag import write_pose_bag

        write_pose_bag(path, trajectory)
        return
    if format not in FORMATS:
        raise InputError(f"unknown trajectory format {format!r}; choose one of {', '.join(FORMATS)} or bag")
    if format == "npz":
        trajectory.save_npz(path)
        return
    t = trajectory.timestamps
    position, q_xyzw = se3.to_quaternion(trajectory.poses, order="xyzw")
    with atomic_open(path, "w") as file:
        if format == "tum":
            file.write("# timestamp tx ty tz qx qy qz qw\n")
            file.write(_format_rows(np.column_stack((t, position, q_xyzw)), "%.9f"))
        elif format == "kitti":
            file.write(_format_rows(trajectory.poses[:, :3, :].reshape(-1, 12), "%.12e"))
        elif format == "euroc":
            file.write(_EUROC_HEADER)
            wxyz = q_xyzw[:, [3, 0, 1, 2]]
            for ns, p, q in zip(np.round(t * 1e9).astype(np.int64), position, wxyz, strict=True):
                file.write(f"{ns}," + ",".join(f"{x:.9f}" for x in (*p, *q)) + "\n")
        else:
            file.write("timestamp,tx,ty,tz,qx,qy,qz,qw\n")
            file.write(_format_rows(np.column_stack((t, position, q_xyzw)), "%.9f").replace(" ", ","))


def associate(
    first: Trajectory, second: Trajectory, *, max_diff: float = 0.01, offset: float = 0.0,
    names: tuple[str, str] = ("first", "second"),
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Match the frames of two trajectories by timestamp, as evo's ``associate_trajectories``.

    Each frame of the shorter trajectory is paired with the nearest frame of the
    longer one if their times differ by at most ``max_diff`` seconds, after
    adding ``offset`` to the timestamps of ``second``; of equally near frames
    (repeated timestamps) the first, as evo's ``np.argmin``.

    Parameters
    ----------
    first, second : Trajectory
    max_diff : float
        Seconds.
    offset : float
        Seconds added to ``second``'s timestamps.
    names : (str, str)
        What the error calls the two (e.g. the files).

    Returns
    -------
    indices_first, indices_second : ndarray of int
        Matched frame indices, in increasing time.

    Raises
    ------
    InputError
        If no frames match.
    """
    t1, t2 = np.asarray(first.timestamps, float), np.asarray(second.timestamps, float) + offset
    swap = len(t2) <= len(t1)  # as evo: iterate over the second when it is not longer
    short, long = (t2, t1) if swap else (t1, t2)
    right = np.clip(np.searchsorted(long, short), 1, len(long) - 1) if len(long) > 1 else np.zeros(len(short), int)
    left = np.maximum(right - 1, 0)
    nearest = np.where(np.abs(long[left] - short) <= np.abs(long[right] - short), left, right)
    nearest = np.searchsorted(long, long[nearest])  # of repeated timestamps the first, as evo's argmin
    keep = np.abs(long[nearest] - short) <= max_diff
    i_short, i_long = np.flatnonzero(keep), nearest[keep]
    if len(i_short) == 0:
        raise InputError(
            f"no matching timestamps within {max_diff} s (offset {offset} s): {names[0]} spans "
            f"[{t1[0]:.3f}, {t1[-1]:.3f}] s, {names[1]} [{t2[0]:.3f}, {t2[-1]:.3f}] s"
        )
    log.info("matched %d frames of %s (%d) and %s (%d)", len(i_short), names[0], len(t1), names[1], len(t2))
    return (i_long, i_short) if swap else (i_short, i_long)
