"""TUM RGB-D layout: ``rgb.txt`` (timestamp, file), ``groundtruth.txt`` (TUM, xyzw) and, optionally,
``depth.txt`` (timestamp, file: 16-bit PNGs, the depth times 5000).

Each image is paired with the nearest ground-truth pose within 0.02 s (as the
benchmark's associate.py); images without one are dropped. Without a
groundtruth.txt the sequence has no poses. With a depth.txt, each image takes the nearest depth image
within 0.02 s as the TUM tools associate them (images without one have no depth: the sequence then
has none); the intrinsics are the published ones of the Freiburg camera the folder's name says (fr1,
fr2, fr3; fr3's images are undistorted), fr1's and fr2's distortion left uncorrected, as the dataset's
authors recommend for its pre-registered depth (``--intrinsics FILE`` with the published coefficients
takes it out: :mod:`vkfpos_filter.vision.camera`).
"""

from pathlib import Path

import numpy as np

from .._files import read_lines
from ..data.trajectory import Trajectory
from ..data.trajectory_io import associate, read_trajectory
from ..errors import FileFormatError, InputError
from ._sequence import Sequence, listed_file, read_depth_png

MAX_DIFF = 0.02
#: TUM RGB-D depth PNGs hold the depth (m) times this.
DEPTH_FACTOR = 5000.0
#: The published pinhole intrinsics (fx, fy, cx, cy) of the Freiburg sensors, 640x480.
FREIBURG_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}


def freiburg_intrinsics(name):
    """K (3, 3) of the Freiburg sensor a sequence's name says (``rgbd_dataset_freiburg1_xyz``), or None."""
    for key, (fx, fy, cx, cy) in FREIBURG_INTRINSICS.items():
        if key in name or key.replace("freiburg", "fr") in name:
            return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return None


def _listed(root, name):
    """(timestamps (M,), files) of a TUM list file (``timestamp filename`` a line), sorted by time."""
    rows = []
    path = root / name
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
    return np.array([t for t, _ in rows]), [p for _, p in rows]


def _depth_reader(root, times):
    """A depth reader for frames at ``times``: the nearest depth image of depth.txt within MAX_DIFF each, or
    None where some frame has none (or there is no depth.txt)."""
    if not (root / "depth.txt").is_file():
        return None
    depth_times, files = _listed(root, "depth.txt")
    frames = Trajectory(times, np.broadcast_to(np.eye(4), (len(times), 4, 4)))
    depth = Trajectory(depth_times, np.broadcast_to(np.eye(4), (len(depth_times), 4, 4)))
    try:
        i_frames, i_depth = associate(frames, depth, max_diff=MAX_DIFF)
    except InputError:  # no depth image near any frame
        return None
    if len(i_frames) != len(times):
        return None
    chosen = [files[i] for i in i_depth]
    return lambda i: read_depth_png(chosen[i], DEPTH_FACTOR)


def is_tum_rgbd(root):
    return (Path(root) / "rgb.txt").is_file()


def open_tum_rgbd(root, split=None):
    root = Path(root)
    if split is not None:
        raise FileFormatError(f"{root}: TUM RGB-D sequences have no train/test split; omit it")
    times, images = _listed(root, "rgb.txt")
    gt_path = root / "groundtruth.txt"
    K = freiburg_intrinsics(root.resolve().name)
    if not gt_path.is_file():
        return [Sequence(root.name, times, None, images, intrinsics=K, _depth_reader=_depth_reader(root, times))]
    gt = read_trajectory(gt_path, "tum")
    frames = Trajectory(times, np.broadcast_to(np.eye(4), (len(times), 4, 4)))
    i_frames, i_gt = associate(frames, gt, max_diff=MAX_DIFF)
    kept = times[i_frames]
    return [Sequence(root.name, kept, gt.poses[i_gt], [images[i] for i in i_frames], intrinsics=K,
                     _depth_reader=_depth_reader(root, kept))]  # fmt: skip
