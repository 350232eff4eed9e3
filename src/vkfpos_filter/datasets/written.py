"""The folder a synthetic dataset is written into (:func:`vkfpos_filter.datasets.synthetic.write_dataset`):
what fits on the disk and in memory, what belongs to an earlier dataset there, and the depth images'
encoding."""

import errno
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

__all__ = ["check_size", "prepare_folder", "owned", "depth_millimetres", "split_numbers", "write_image",
           "DATASET_FILES", "DEPTH_UNKNOWN"]  # fmt: skip

#: What :func:`write_dataset` writes at the top of its folder (besides the seq-XX folders).
DATASET_FILES = ("TrainSplit.txt", "TestSplit.txt", "pose_stats.txt", "scene.json")

#: Bytes a rendered frame takes on disk at most, per pixel (a PNG of the textured room compresses to
#: about 1 byte a pixel; 3 is an uncompressed one, and 2 more its depth) and for its pose file.
DISK_PER_PIXEL, DISK_PER_FRAME = 5, 256
#: 7-Scenes' depth images: uint16 millimetres, this value where the depth is unknown.
DEPTH_UNKNOWN = 65535


def depth_millimetres(depth: np.ndarray) -> np.ndarray:
    """z-depth (m) as a 7-Scenes depth image: uint16 millimetres, DEPTH_UNKNOWN where unknown or beyond."""
    mm = np.round(np.nan_to_num(depth, nan=0.0) * 1000.0)
    return np.where((mm > 0) & (mm < DEPTH_UNKNOWN), mm, DEPTH_UNKNOWN).astype(np.uint16)


#: Bytes of memory a frame of a sequence's trajectory takes while it is made (poses and their steps).
MEMORY_PER_FRAME = 4096


def check_size(out: Path, frames: int, sequences: int, width: int, height: int) -> None:
    """Refuse, before writing anything, a dataset that cannot fit on the disk of ``out`` or a sequence whose
    trajectory cannot fit in memory, with the figures."""

    disk = frames * sequences * (DISK_PER_PIXEL * width * height + DISK_PER_FRAME)
    existing = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    free = shutil.disk_usage(existing).free
    if disk > free:
        raise InputError(f"{sequences} sequence(s) of {frames} frames at {width}x{height} need up to "
                         f"{disk / 2**30:.3g} GiB; {existing} has {free / 2**30:.3g} GiB free")  # fmt: skip
    try:
        memory = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not told: no bound
        return
    if frames * MEMORY_PER_FRAME > memory:
        raise InputError(f"a sequence of {frames} frames needs about {frames * MEMORY_PER_FRAME / 2**30:.3g} GiB "
                         f"of memory while it is made; {memory / 2**30:.3g} GiB are available")  # fmt: skip


def owned(entry: Path) -> bool:
    """Whether ``entry`` of an output folder is what :func:`write_dataset` writes: the dataset files, or a
    seq-XX folder (complete or partial) holding frames only."""
    if entry.name in DATASET_FILES and entry.is_file():
        return True
    if not (entry.is_dir() and re.fullmatch(r"\.?seq-\d+(\.partial)?", entry.name)):
        return False
    frames = r"frame-\d{6}\.(color\.png|pose\.txt|depth\.png)"
    return all(f.is_file() and re.fullmatch(frames, f.name) for f in entry.iterdir())


def prepare_folder(out: Path, overwrite: bool) -> None:
    """Create ``out``, or check that it is empty; with ``overwrite``, remove an earlier synthetic dataset
    there (its seq-XX folders of frames and DATASET_FILES), and refuse anything else."""
    out.mkdir(parents=True, exist_ok=True)
    entries = sorted(out.iterdir())
    if not entries:
        return
    if not overwrite:
        raise InputError(
            f"{out} is not empty ({entries[0].name}, ...); choose an empty folder or overwrite it (--overwrite)"
        )
    ours = [e for e in entries if owned(e)]
    others = [e.name for e in entries if e not in ours]
    if others:
        raise InputError(f"{out} holds files that are not a synthetic dataset ({', '.join(others[:3])}); not touched")
    for entry in ours:
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def split_numbers(sequences: int) -> tuple[list[int], list[int]]:
    """Sequence numbers (1-based) for training and testing: the last quarter (at least one) is held out;
    a single sequence is a test sequence (nothing is left to train on)."""
    held_out = max(1, sequences // 4)
    numbers = list(range(1, sequences + 1))
    return numbers[: sequences - held_out], numbers[sequences - held_out :]


def write_image(path: Path, image: np.ndarray) -> None:
    """cv2.imwrite, whose failure (a full disk) is an OSError naming the file rather than a False."""
    if not cv2.imwrite(str(path), image):
        raise OSError(errno.EIO, "the image could not be written (is the disk full?)", str(path))
