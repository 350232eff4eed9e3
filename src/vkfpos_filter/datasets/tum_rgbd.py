"""TUM RGB-D layout: ``rgb.txt`` (timestamp, file) and ``groundtruth.txt`` (TUM, xyzw).

Each image is paired with the nearest ground-truth pose within 0.02 s (as the
benchmark's associate.py); images without one are dropped. Without a
groundtruth.txt the sequence has no poses.
"""

from pathlib import Path

import numpy as np

from .._files import read_lines
from ..errors import FileFormatError
from ..trajectory import Trajectory
from ..trajectory_io import associate, read_trajectory
from ._sequence import Sequence, listed_file

MAX_DIFF = 0.02


def is_tum_rgbd(root):
    return (Path(root) / "rgb.txt").is_file()


def open_tum_rgbd(root, split=None):
    root = Path(root)
    if split is not None:
        raise FileFormatError(f"{root}: TUM RGB-D sequences have no train/test split; omit it")
    rows = []
    path = root / "rgb.txt"
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 2:
            raise FileFormatError(f"{path}:{number}: expected 'timestamp filename', got {line!r}")
        try:
            timestamp = float(fields[0])
        except ValueError as error:
            raise FileFormatError(f"{path}:{number}: not a timestamp ({error})") from error
        if not np.isfinite(timestamp):
            raise FileFormatError(f"{path}:{number}: timestamp {fields[0]!r} is not finite")
        rows.append((timestamp, listed_file(root, fields[1], path, number)))
    if not rows:
        raise FileFormatError(f"{path}: no images listed")
    rows.sort(key=lambda row: row[0])
    times = np.array([t for t, _ in rows])
    images = [p for _, p in rows]
    gt_path = root / "groundtruth.txt"
    if not gt_path.is_file():
        return [Sequence(root.name, times, None, images)]
    gt = read_trajectory(gt_path, "tum")
    frames = Trajectory(times, np.broadcast_to(np.eye(4), (len(times), 4, 4)))
    i_frames, i_gt = associate(frames, gt, max_diff=MAX_DIFF)
    return [Sequence(root.name, times[i_frames], gt.poses[i_gt], [images[i] for i in i_frames])]
