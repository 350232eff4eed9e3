"""Files in and out: atomic writes (a temporary file beside the target, then a rename), text read
with or without a UTF-8 byte-order mark, and ``.npz`` archives read key by key with every failure
named."""

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import FileFormatError

#: Temporary files are named ``.NAME.vkfpos-PID-XXXXXXXX.tmp`` beside the target NAME.
TEMPORARY_TAG = ".vkfpos-"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def _remove_stale_temporaries(path):
    """Delete the temporary files a killed write of ``path`` left behind (their process is gone)."""
    for stale in path.parent.glob(f".{path.name}{TEMPORARY_TAG}*.tmp"):
        pid = stale.name[len(f".{path.name}{TEMPORARY_TAG}") :].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            stale.unlink(missing_ok=True)


@contextmanager
def atomic_open(path, mode="w"):
    """Open a temporary file beside ``path``; on success it replaces ``path``, on error it vanishes.

    Temporary files of earlier writes of ``path`` whose process was killed are deleted first.
    """
    path = Path(path)
    _remove_stale_temporaries(path)
    prefix = f".{path.name}{TEMPORARY_TAG}{os.getpid()}-"
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as file:
            yield file
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # as a plainly created file, not mkstemp's 0600
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def atomic_savez(path, arrays):
    """``np.savez`` of a dict of arrays to exactly ``path``, atomically."""
    with atomic_open(path, "wb") as file:
        np.savez(file, **arrays)


def atomic_savefig(figure, path, **options):
    """``figure.savefig`` to ``path`` atomically, in the format its extension names."""
    path = Path(path)
    with atomic_open(path, "wb") as file:
        figure.savefig(file, format=path.suffix.lstrip(".").lower(), **options)


def write_json(path, data):
    """Write JSON atomically (NaN written as null)."""

    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {key: clean(v) for key, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value

    with atomic_open(Path(path), "w") as file:
        json.dump(clean(data), file, indent=2)
        file.write("\n")


def read_lines(path):
    """The lines of a UTF-8 text file (a leading byte-order mark dropped), or a FileFormatError."""
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise FileFormatError(f"{path}: not a UTF-8 text file ({error.reason} at byte {error.start})") from error
    return text.splitlines()


def _reason(error):
    """Why numpy or zipfile could not read an archive or entry; pickled data is named as such (numpy's own
    text suggests loading it unsafely)."""
    if isinstance(error, ValueError) and "pickle" in str(error):
        return "it holds pickled Python objects, which are never loaded: they could run code"
    return str(error)


def open_npz(path, expected):
    """An open ``.npz`` archive (use it in a ``with``), or a FileFormatError saying ``expected``."""
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as error:  # zipfile and numpy raise many types on a corrupt archive
        raise FileFormatError(f"{path}: not a readable .npz archive ({_reason(error)}); expected {expected}") from error
    if not hasattr(archive, "files"):
        raise FileFormatError(f"{path}: a single array, expected an .npz archive of {expected}")
    return archive


def npz_array(archive, key, path, kinds="biuf"):
    """One key of an open archive whose dtype kind is one of ``kinds`` (default: real numbers and
    booleans), or a FileFormatError naming the file and the key."""
    try:
        value = archive[key]
    except Exception as error:  # zipfile and numpy raise many types on a corrupt entry
        raise FileFormatError(f"{path}: `{key}` cannot be read ({_reason(error)})") from error
    if value.dtype.kind not in kinds:
        raise FileFormatError(f"{path}: `{key}` must hold real numbers, got dtype {value.dtype}")
    return value
