"""The Sequence: timestamped frames with optional poses and lazy image access."""

import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import FileFormatError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


class ImageReadError(FileFormatError):
    """An image file is missing or does not decode."""


def natural_key(path):
    """Sort key that orders frame2 before frame10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", Path(path).name)]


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
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise ImageReadError(f"{path}: the image does not decode (corrupt or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@dataclass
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
    """

    name: str
    timestamps: np.ndarray
    poses: np.ndarray = None
    image_paths: list = None
    stats: dict = field(default_factory=dict)
    _reader: object = field(default=None, repr=False)

    def __len__(self):
        return len(self.timestamps)

    def read_image(self, i):
        """Frame i as RGB uint8 (H, W, 3); raises ImageReadError naming the file."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range for {self.name!r} with {len(self)} frames")
        if self._reader is not None:
            return self._reader(i)
        return read_rgb(self.image_paths[i])
