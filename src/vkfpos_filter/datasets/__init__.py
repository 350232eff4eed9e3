"""Datasets: 7-Scenes, Cambridge Landmarks, TUM RGB-D, image folders, videos, and the synthetic scene.

:func:`open_dataset` recognizes the layout of a path and returns its sequences;
each :class:`Sequence` has ``name``, ``timestamps`` (s), ``poses`` (N, 4, 4)
T_wc in metres or None, ``image_paths`` and ``read_image(i)`` (RGB uint8). A ROS bag's image topic is a
sequence too (:mod:`.rosbag`, the ``[ros]`` extra).

May import: :mod:`vkfpos_filter.data`, :mod:`vkfpos_filter.lie` and the root's helpers.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

from .._files import as_path
from ..errors import FileFormatError, InputError
from ._sequence import ImageReadError, Sequence, natural_key, read_rgb
from .cambridge import is_cambridge, open_cambridge
from .generic import VIDEO_SUFFIXES, is_image_folder, open_image_folder, open_video
from .seven_scenes import is_seven_scenes, open_seven_scenes
from .tum_rgbd import is_tum_rgbd, open_tum_rgbd

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = ["open_dataset", "open_sequence", "Sequence", "ImageReadError", "read_rgb", "natural_key", "LAYOUTS"]

LAYOUTS = ("7scenes", "cambridge", "tum", "images", "video")


def detect_layout(path):
    """The layout name of a dataset path (see LAYOUTS)."""
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return "video"
        raise FileFormatError(f"{path}: a file must be a video ({', '.join(VIDEO_SUFFIXES)}); datasets are folders")
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such dataset folder or video")
    for name, test in (("7scenes", is_seven_scenes), ("cambridge", is_cambridge), ("tum", is_tum_rgbd)):
        if test(path):
            return name
    if is_image_folder(path):
        return "images"
    raise FileFormatError(
        f"{path}: not a recognized dataset: expected 7-Scenes (seq-XX/frame-*.color.png), Cambridge "
        f"(dataset_train.txt), TUM RGB-D (rgb.txt), a folder of images, or a video"
    )


def open_dataset(
    path: PathLike, split: str | None = None, *, layout: str | None = None, poses: PathLike | None = None
) -> list[Sequence]:
    """Open a dataset and return its sequences.

    Parameters
    ----------
    path : str or Path
        A 7-Scenes scene folder, a Cambridge Landmarks scene folder, a TUM RGB-D
        sequence folder, a folder of images, or a video file.
    split : {"train", "test"} or None
        None means every sequence the folder has.
    layout : str, optional
        Override the detected layout (one of LAYOUTS).
    poses : str or Path, optional
        A poses file for an image folder or a video.

    Returns
    -------
    list of Sequence
    """
    if split not in (None, "train", "test"):
        raise InputError(f"split must be 'train', 'test' or None, got {split!r}")
    path = as_path(path, "path")
    layout = layout or detect_layout(path)
    if layout not in LAYOUTS:
        raise InputError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    if poses is not None and layout not in ("images", "video"):
        raise InputError(f"`poses` applies to image folders and videos, not to {layout}")
    if split is not None and layout in ("images", "video"):
        raise InputError(f"{path}: an image folder or a video has no {split!r} split")
    if layout == "7scenes":
        sequences = open_seven_scenes(path, split)
    elif layout == "cambridge":
        sequences = open_cambridge(path, split)
    elif layout == "tum":
        sequences = open_tum_rgbd(path, split)
    elif layout == "images":
        sequences = open_image_folder(path, poses)
    else:
        sequences = open_video(path, poses)
    if not sequences:
        raise FileFormatError(f"{path}: no sequences" + (f" in split {split!r}" if split else ""))
    return sequences


def open_sequence(path: PathLike) -> Sequence:
    """One sequence: of a dataset folder that holds one, or one ``seq-XX`` folder of a 7-Scenes scene.

    Raises
    ------
    FileFormatError
        Naming the folder where it holds several sequences.
    """
    path = as_path(path, "path")
    if re.fullmatch(r"seq-\d+", path.name) and is_seven_scenes(path.parent):
        sequences = [s for s in open_dataset(path.parent) if s.name.endswith("/" + path.name)]
    else:
        sequences = open_dataset(path)
    if len(sequences) > 1:
        names = ", ".join(s.name for s in sequences[:4]) + (", ..." if len(sequences) > 4 else "")
        raise FileFormatError(f"{path}: holds {len(sequences)} sequences ({names}); give the folder of one")
    return sequences[0]
