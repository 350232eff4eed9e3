"""Microsoft 7-Scenes layout (also written by `vkfpos synth`).

``<scene>/seq-XX/frame-XXXXXX.color.png`` with ``frame-XXXXXX.pose.txt`` (4x4
T_wc), split files ``TrainSplit.txt`` / ``TestSplit.txt`` (or AtLoc's
``train_split.txt`` / ``test_split.txt``) listing ``sequenceN`` lines,
optional ``pose_stats.txt`` (translation mean, then std) and ``stats.txt``
(pixel mean, then pixel variance, RGB in [0, 1]). Frames are at 30 Hz.
"""

import json
import re
from pathlib import Path

import numpy as np

from .._files import read_lines
from ..errors import FileFormatError
from ..lie import so3
from ._sequence import Sequence, natural_key, number_rows, read_depth_png

FPS = 30.0
#: 7-Scenes' depth images: uint16 millimetres (65535 where unknown).
DEPTH_SCALE = 1000.0
#: fx = fy = 585, principal point (320, 240): the calibration used for 7-Scenes' 640x480 frames (as in
#: Shotton et al. 2013's scene coordinate regression and its followers).
SEVEN_SCENES_INTRINSICS = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
_SPLIT_FILES = {"train": ("TrainSplit.txt", "train_split.txt"), "test": ("TestSplit.txt", "test_split.txt")}


def is_seven_scenes(root):
    root = Path(root)
    if any((root / name).is_file() for names in _SPLIT_FILES.values() for name in names):
        return True
    return any(p.is_dir() and any(p.glob("frame-*.color.*")) for p in root.glob("seq-*"))


def read_split(path):
    """Sequence numbers listed in a split file (``sequence1`` lines; ``#`` lines ignored)."""
    numbers = []
    for number, line in enumerate(read_lines(path), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        match = re.fullmatch(r"sequence\s*(\d+)", line, re.IGNORECASE)
        if match is None:
            raise FileFormatError(f"{path}:{number}: expected a line like 'sequence1', got {line!r}")
        numbers.append(int(match.group(1)))
    return numbers


def _two_rows(path):
    values = number_rows(path)
    if values.shape != (2, 3) or not np.all(np.isfinite(values)):
        raise FileFormatError(f"{path}: expected two rows of three finite numbers, got shape {values.shape}")
    return values[0], values[1]


def read_pose_stats(path):
    """pose_stats.txt: (translation mean, translation std), each (3,) in metres."""
    mean, std = _two_rows(path)
    if np.any(std <= 0):
        raise FileFormatError(f"{path}: row 2 holds translation standard deviations and must be positive")
    return mean, std


def read_pixel_stats(path):
    """stats.txt: (pixel mean, pixel std), RGB in [0, 1]; the file's second row is a variance."""
    mean, variance = _two_rows(path)
    if np.any(variance <= 0):
        raise FileFormatError(f"{path}: row 2 holds pixel variances and must be positive")
    return mean, np.sqrt(variance)


def read_stats(root):
    """pose_stats.txt and stats.txt of a scene folder, as a dict (empty when absent)."""
    stats = {}
    pose_stats, pixel_stats = Path(root) / "pose_stats.txt", Path(root) / "stats.txt"
    if pose_stats.is_file():
        stats["translation_mean"], stats["translation_std"] = read_pose_stats(pose_stats)
    if pixel_stats.is_file():
        stats["pixel_mean"], stats["pixel_std"] = read_pixel_stats(pixel_stats)
    return stats


def _read_pose(path):
    if not path.is_file():
        raise FileFormatError(f"{path}: pose file missing for this frame")
    T = number_rows(path)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise FileFormatError(f"{path}: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not so3.is_valid(R, 1e-3):
        raise FileFormatError(f"{path}: the 3x3 block is not a rotation matrix")
    T = T.copy()
    T[:3, :3] = so3.project(R)
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def read_sequence(folder, name, stats, intrinsics=None):
    """One ``seq-XX`` folder as a Sequence (frames sorted by number), with its depth images where every frame
    has one (``frame-XXXXXX.depth.png``)."""
    images = sorted(Path(folder).glob("frame-*.color.*"), key=natural_key)
    if not images:
        raise FileFormatError(f"{folder}: no frame-XXXXXX.color.png images")
    frame_numbers = [int(re.search(r"frame-(\d+)", p.name).group(1)) for p in images]
    poses = np.stack([_read_pose(p.with_name(p.name.split(".")[0] + ".pose.txt")) for p in images])
    depths = [p.with_name(p.name.split(".")[0] + ".depth.png") for p in images]
    reader = (lambda i: read_depth_png(depths[i], DEPTH_SCALE)) if all(p.is_file() for p in depths) else None
    return Sequence(name, np.asarray(frame_numbers, float) / FPS, poses, images, stats,
                    intrinsics=intrinsics, _depth_reader=reader)  # fmt: skip


def scene_intrinsics(root):
    """The pinhole matrix (3, 3, OpenCV's convention) of a scene folder's images: a synthetic scene's own
    (``scene.json``), else the calibration the 7-Scenes literature uses for its 640x480 frames
    (:data:`SEVEN_SCENES_INTRINSICS`; the dataset's depth is not registered to its colour images, so depth
    read at a colour pixel is off by the offset between the two cameras: on the synthetic room, a 25 mm
    offset leaves the geometric RPR's accuracy nearly as it was but its covariance overconfident, NEES up to
    about 29, ``benchmarks/RESULTS.md``)."""
    info = Path(root) / "scene.json"
    if info.is_file():
        try:
            K = np.array(json.loads(info.read_text())["intrinsics_opencv"], dtype=float)
        except (ValueError, KeyError, TypeError):
            K = None
        if K is not None and K.shape == (3, 3) and np.isfinite(K).all():
            return K
    return SEVEN_SCENES_INTRINSICS.copy()


def open_seven_scenes(root, split=None):
    """The sequences of a 7-Scenes scene folder; ``split`` "train", "test" or None (all)."""
    root = Path(root)
    stats = read_stats(root)
    available = {
        int(m.group(1)): p for p in root.glob("seq-*") if p.is_dir() and (m := re.fullmatch(r"seq-(\d+)", p.name))
    }
    if split is None:
        numbers = sorted(available)
    else:
        split_file = next((root / n for n in _SPLIT_FILES[split] if (root / n).is_file()), None)
        if split_file is None:
            raise FileFormatError(f"{root}: no {' or '.join(_SPLIT_FILES[split])} for split {split!r}")
        numbers = read_split(split_file)
        missing = [n for n in numbers if n not in available]
        if missing:
            raise FileFormatError(
                f"{split_file}: lists sequence{missing[0]}, but {root}/seq-{missing[0]:02d} is missing"
            )
    K = scene_intrinsics(root)
    return [read_sequence(available[n], f"{root.name}/seq-{n:02d}", stats, K) for n in numbers]
