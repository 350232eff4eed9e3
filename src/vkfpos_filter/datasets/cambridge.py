"""Cambridge Landmarks layout.

``dataset_train.txt`` / ``dataset_test.txt``: three header lines, then
``seqN/frameXXXXX.png X Y Z W P Q R`` where XYZ is the camera centre and the
wxyz quaternion the world-to-camera rotation, so ``T_wc = [R(q)^T | c]``. The
images carry no timestamps: frame numbers are taken at 30 Hz.
"""

import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from .._files import read_lines
from ..errors import FileFormatError
from ..lie import se3, so3
from ._sequence import Sequence, listed_file, natural_key

FPS = 30.0
_FILES = {"train": ("dataset_train.txt",), "test": ("dataset_test.txt",)}


def is_cambridge(root):
    return any((Path(root) / name).is_file() for names in _FILES.values() for name in names)


def _read_list(path):
    path = Path(path)
    rows = []
    lines = read_lines(path)
    for number, line in enumerate(lines[3:], start=4):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 8:
            raise FileFormatError(
                f"{path}:{number}: expected 'seqN/frameXXXXX.png X Y Z W P Q R', got {len(fields)} fields"
            )
        try:
            values = [float(x) for x in fields[1:]]
        except ValueError as error:
            raise FileFormatError(f"{path}:{number}: not a number ({error})") from error
        if not np.all(np.isfinite(values)):
            raise FileFormatError(f"{path}:{number}: NaN or inf in the pose 'X Y Z W P Q R'")
        listed_file(path.parent, fields[0], path, number)
        rows.append((fields[0], np.array(values), number))
    return rows


def open_cambridge(root, split=None):
    """The sequences (one per ``seqN`` folder) of a Cambridge Landmarks scene."""
    root = Path(root)
    splits = ("train", "test") if split is None else (split,)
    groups = defaultdict(list)
    for s in splits:
        path = root / _FILES[s][0]
        if not path.is_file():
            if split is None:
                continue
            raise FileFormatError(f"{root}: no {_FILES[s][0]} for split {s!r}")
        for name, values, number in _read_list(path):
            q = values[3:]
            norm = np.linalg.norm(q)
            if abs(norm - 1.0) > 1e-3:
                raise FileFormatError(f"{path}:{number}: quaternion norm {norm:.6g}, expected 1")
            R_cw = so3.from_quaternion(q / norm, order="wxyz")
            groups[str(Path(name).parent)].append((name, se3.from_rotation_translation(R_cw.T, values[:3])))
    sequences = []
    for folder in sorted(groups, key=natural_key):
        frames = sorted(groups[folder], key=lambda item: natural_key(item[0]))
        numbers = [
            int(m.group(1)) if (m := re.search(r"(\d+)\D*$", Path(n).stem)) else i for i, (n, _) in enumerate(frames)
        ]
        if len(set(numbers)) != len(numbers):
            raise FileFormatError(f"{root}: {folder} lists a frame twice")
        sequences.append(
            Sequence(
                f"{root.name}/{folder}",
                np.asarray(numbers, float) / FPS,
                np.stack([T for _, T in frames]),
                [root / n for n, _ in frames],
            )
        )
    return sequences
