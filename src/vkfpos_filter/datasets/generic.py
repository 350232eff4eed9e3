"""A folder of images with an optional poses file, or a video file.

Poses come from ``poses=`` or, when present in the folder, a file named
poses.txt, poses.tum, poses.csv, groundtruth.txt, groundtruth.csv or
trajectory.txt, in any format :mod:`vkfpos_filter.data.trajectory_io` reads. With as
many poses as images they pair in order (and give the timestamps); otherwise
numeric file names are taken as timestamps and matched within 0.02 s.
"""

from pathlib import Path

import cv2
import numpy as np

from .._files import IMAGE_SUFFIXES
from ..data.trajectory import Trajectory
from ..data.trajectory_io import associate, detect_format, read_trajectory
from ..errors import FileFormatError
from ._sequence import ImageReadError, Sequence, natural_key

FPS = 30.0
POSE_FILES = ("poses.txt", "poses.tum", "poses.csv", "groundtruth.txt", "groundtruth.csv", "trajectory.txt")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def is_image_folder(root):
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in Path(root).iterdir() if p.is_file())


def _numeric_stem(path):
    try:
        return float(path.stem)
    except ValueError:
        return None


def _pair_poses(images, timestamps, poses_path):
    trajectory = read_trajectory(poses_path)
    if len(trajectory) == len(images):
        stamped = timestamps if detect_format(poses_path) == "kitti" else trajectory.timestamps  # KITTI has none
        return images, stamped, trajectory.poses
    if any(_numeric_stem(p) is None for p in images):
        raise FileFormatError(
            f"{poses_path}: {len(trajectory)} poses for {len(images)} images; with unequal counts the image "
            f"names must be timestamps to match them"
        )
    frames = Trajectory(timestamps, np.broadcast_to(np.eye(4), (len(images), 4, 4)))
    i_frames, i_poses = associate(frames, trajectory, max_diff=0.02)
    return [images[i] for i in i_frames], timestamps[i_frames], trajectory.poses[i_poses]


def open_image_folder(root, poses=None):
    root = Path(root)
    images = sorted((p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
    stems = [_numeric_stem(p) for p in images]
    numeric = all(s is not None for s in stems) and len(set(stems)) == len(stems)
    if numeric:
        order = np.argsort(stems)
        images, timestamps = [images[i] for i in order], np.asarray(stems, float)[order]
    else:
        timestamps = np.arange(len(images)) / FPS
    poses_path = (
        Path(poses) if poses is not None else next((root / n for n in POSE_FILES if (root / n).is_file()), None)
    )
    if poses_path is None:
        return [Sequence(root.name, timestamps, None, images)]
    images, timestamps, T = _pair_poses(images, timestamps, poses_path)
    return [Sequence(root.name, np.asarray(timestamps, float), T, images)]


class _VideoReader:
    """Random access to video frames through cv2.VideoCapture (sequential reads are fast)."""

    def __init__(self, path):
        self.path = Path(path)
        self._capture = None
        self._next = 0

    def __call__(self, i):
        if self._capture is None or i != self._next:
            if self._capture is None:
                self._capture = cv2.VideoCapture(str(self.path))
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, frame = self._capture.read()
        if not ok or frame is None:
            raise ImageReadError(f"{self.path}: frame {i} does not decode")
        self._next = i + 1
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


def open_video(path, poses=None):
    path = Path(path)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ImageReadError(f"{path}: OpenCV cannot open this video")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = capture.get(cv2.CAP_PROP_FPS) or FPS
    capture.release()
    if count <= 0:
        raise ImageReadError(f"{path}: the video holds no frames")
    timestamps = np.arange(count) / fps
    T = None
    if poses is not None:
        trajectory = read_trajectory(poses)
        if len(trajectory) != count:
            raise FileFormatError(f"{poses}: {len(trajectory)} poses for the {count} frames of {path}")
        T, timestamps = trajectory.poses, trajectory.timestamps
    return [Sequence(path.stem, timestamps, T, None, _reader=_VideoReader(path))]
