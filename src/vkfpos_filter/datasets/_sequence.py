"""The Sequence: timestamped frames with optional poses and lazy image access."""

import dataclasses
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .._files import read_lines
from .._opencv_log import errors_only
from ..data.trajectory import time_span
from ..errors import FileFormatError

log = logging.getLogger(__name__)


class ImageReadError(FileFormatError):
    """An image file is missing or does not decode."""


def natural_key(path):
    """Sort key that orders frame2 before frame10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", Path(path).name)]


def listed_file(root, name, listing, number):
    """The file ``name`` of line ``number`` of the list ``listing``, inside the dataset folder ``root``;
    an absolute name or one that leaves ``root`` (``..``) is a FileFormatError naming the line."""
    relative = Path(name)
    if relative.is_absolute() or ".." in relative.parts:
        raise FileFormatError(f"{listing}:{number}: {name!r} leaves the dataset folder; expected a path inside {root}")
    return Path(root) / relative


def number_rows(path):
    """The rows of numbers of a whitespace-separated text file (``#`` lines skipped): (rows, columns)
    float64, or a FileFormatError naming the line."""
    rows = []
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            rows.append([float(x) for x in line.replace(",", " ").split()])
        except ValueError as error:
            raise FileFormatError(f"{path}:{number}: not a number ({error})") from error
        if len(rows[-1]) != len(rows[0]):
            raise FileFormatError(f"{path}:{number}: {len(rows[-1])} numbers, the first row has {len(rows[0])}")
    return np.array(rows).reshape(len(rows), -1)


def read_rgb(path):
    """Read an image file as RGB uint8 of shape (H, W, 3) with OpenCV.

    Raises
    ------
    ImageReadError
        Naming the file, if it is missing or does not decode.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: image file not found")
    data = np.fromfile(path, dtype=np.uint8)
    try:  # OpenCV's own warnings on a corrupt file held back: the error says it
        with errors_only(not log.isEnabledFor(logging.DEBUG), silent=True):
            image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    except (cv2.error, MemoryError) as error:  # e.g. a header claiming a gigantic image
        raise ImageReadError(f"{path}: the image does not decode ({str(error).strip().splitlines()[-1]})") from error
    if image is None:
        raise ImageReadError(f"{path}: the image does not decode (corrupt or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path, scale):
    """A 16-bit depth image as z-depth (H, W) float32 (m): the values over ``scale`` (1000 for millimetres,
    5000 for TUM RGB-D); 0 and 65535 read as unknown (0)."""
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: depth image not found")
    with errors_only(not log.isEnabledFor(logging.DEBUG), silent=True):  # the error below says it
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ImageReadError(f"{path}: the depth image does not decode (corrupt, or not a 16-bit PNG)")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ImageReadError(f"{path}: a {raw.dtype} image with {1 if raw.ndim == 2 else raw.shape[2]} channel(s); "
                             "depth is read from 16-bit single-channel PNG only (values per metre: "
                             "--depth-scale)")  # fmt: skip
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[raw == 65535] = 0.0
    return depth


@dataclass(repr=False)
class Sequence:
    """One sequence of frames.

    Attributes
    ----------
    name : str
    timestamps : ndarray of shape (N,)
        Seconds, strictly increasing.
    poses : ndarray of shape (N, 4, 4) or None
        Ground truth T_wc in metres, None when unknown.
    image_paths : list of Path or None
        The frame files, when the frames are files.
    stats : dict
        Dataset statistics when present: ``translation_mean``, ``translation_std``
        (m, from 7-Scenes' pose_stats.txt), ``pixel_mean``, ``pixel_std`` (RGB in
        [0, 1], from stats.txt, whose second row is a variance).
    intrinsics : ndarray of shape (3, 3) or None
        Pinhole matrix K of the images, OpenCV's convention (pixel centres at whole coordinates), where
        known.
    distortion : ndarray or None
        The images' lens distortion, OpenCV's coefficients (``vkfpos_filter.vision.camera``); None where they are
        undistorted (or taken as such).
    """

    name: str
    timestamps: np.ndarray
    poses: np.ndarray | None = None
    image_paths: list | None = None
    stats: dict = field(default_factory=dict)
    _reader: object = field(default=None, repr=False)
    intrinsics: np.ndarray | None = None
    _depth_reader: object = field(default=None, repr=False)
    distortion: np.ndarray | None = None

    def __repr__(self):
        poses = "with poses" if self.poses is not None else "no poses"
        return f"Sequence({self.name!r}: {time_span(np.asarray(self.timestamps))}, {poses})"

    def __len__(self):
        return len(self.timestamps)

    def with_depth(self, paths: list, scale: float = 1000.0) -> "Sequence":
        """A copy whose frames read their depth from 16-bit PNG ``paths`` (one a frame; :func:`read_depth_png`
        with ``scale``)."""
        if len(paths) != len(self):
            raise FileFormatError(f"{self.name}: {len(paths)} depth images for {len(self)} frames")
        chosen = list(paths)
        return dataclasses.replace(self, _depth_reader=lambda i: read_depth_png(chosen[i], scale))

    @property
    def has_depth(self):
        """Whether the frames have depth images (:meth:`read_depth`)."""
        return self._depth_reader is not None

    def read_depth(self, i):
        """Frame i's z-depth (H, W) float (m, registered to its image; 0 where unknown)."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range for {self.name!r} with {len(self)} frames")
        if self._depth_reader is None:
            raise FileFormatError(f"{self.name}: the sequence has no depth images")
        return self._depth_reader(i)

    def read_image(self, i):
        """Frame i as RGB uint8 (H, W, 3); raises ImageReadError naming the file."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range for {self.name!r} with {len(self)} frames")
        if self._reader is not None:
            return self._reader(i)
        return read_rgb(self.image_paths[i])
