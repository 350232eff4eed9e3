"""Files in and out: the output rule, atomic writes (a temporary file beside the target, then a rename),
text read with or without a UTF-8 byte-order mark, and ``.npz`` archives read key by key with every
failure named.

The output rule, which every verb's outputs go through (:func:`check_outputs`, before any work):

- never onto a path the run reads (links resolved), nor two outputs onto one path;
- never into a folder the run scans for inputs (a dataset sequence, a models folder) under a name its
  reader would take as input (:func:`read_as_input`); beside an input *file* is fine;
- a device, a pipe or a socket is written in place, never replaced by a rename (:func:`atomic_open`),
  and no name is derived beside one (:func:`derived_path`);
- never into a missing or read-only folder, nor onto a folder.
"""

import json
import math
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InputError

#: Image files, as the dataset readers take them.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
#: Besides images, what a reader that scans a folder takes as input: text (poses, image lists, splits,
#: statistics), tables and models.
SCANNED_SUFFIXES = (".txt", ".csv", ".onnx")
#: Names the readers take whatever their suffix (the image folder's poses files).
SCANNED_NAMES = ("poses.tum",)


def as_path(value: object, name: str) -> Path:
    """``value`` (a str or os.PathLike) as a Path; an InputError naming the parameter ``name`` otherwise."""
    if isinstance(value, str | os.PathLike) and str(value):
        return Path(value)
    raise InputError(f"`{name}` must be a file or folder path (str or os.PathLike), got {type(value).__name__}")


def is_special(path) -> bool:
    """Whether ``path`` exists and is neither a regular file nor a folder: a device, a pipe, a socket."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def read_as_input(name: str) -> bool:
    """Whether a reader that scans a folder takes a file of this name as input."""
    lower = name.lower()
    return lower.endswith(IMAGE_SUFFIXES + SCANNED_SUFFIXES) or lower in SCANNED_NAMES


def derived_path(path, tag: str) -> Path:
    """``PATH_STEM_tag<suffix>`` beside ``path`` (one output of several named after it); an InputError
    where ``path`` is a device or a pipe, beside which nothing is made."""
    path = Path(path)
    if is_special(path):
        raise InputError(f"{path} is a device or a pipe: it takes one output, written in place, and no file "
                         f"is made beside it (here {path.stem}_{tag}{path.suffix}); give a file name")  # fmt: skip
    return path.with_name(f"{path.stem}_{tag}{path.suffix}")


def check_outputs(inputs, outputs) -> None:
    """Refuse, before any work, an output that breaks the output rule (module notes).

    Parameters
    ----------
    inputs, outputs : iterable of (flag, path)
        What the run reads (files or folders; a folder is scanned) and writes, named by the option that
        gave them (path None where not given).

    Raises
    ------
    InputError
        Naming the output, its option and what it would overwrite.
    """
    seen: dict[str, tuple] = {}
    scanned: list[tuple] = []
    for flag, path in inputs:
        if path is None:
            continue
        real = os.path.realpath(path)
        seen.setdefault(real, (flag, path, "input"))
        if os.path.isdir(real):
            scanned.append((flag, path, real))
    for flag, path in outputs:
        if path is None:
            continue
        if os.path.isdir(path) or str(path).endswith(os.sep):
            raise InputError(f"{path} ({flag}) is a folder; expected a file name")
        real = os.path.realpath(path)
        if real in seen:
            other_flag, other_path, kind = seen[real]
            raise InputError(
                f"{path} ({flag}) would overwrite the {kind} {other_path} ({other_flag}); give the output another path"
            )
        seen[real] = (flag, path, "output")
        if is_special(real):
            continue  # written in place
        folder = os.path.dirname(real)
        if not os.path.isdir(folder):
            raise InputError(f"{path} ({flag}): the folder {os.path.dirname(os.path.abspath(path))} does not exist")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{path} ({flag}): the folder {folder} is not writable")
        for input_flag, input_path, root in scanned:
            if real.startswith(root.rstrip(os.sep) + os.sep) and read_as_input(os.path.basename(real)):
                raise InputError(
                    f"{path} ({flag}) lies in the input folder {input_path} ({input_flag}) under a name its reader "
                    "takes as input; write it elsewhere"
                )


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


class _OutputSet:
    """The outputs of one :func:`written_together` block: regular files' temporaries and the contents of
    devices and pipes, committed together."""

    def __init__(self):
        self.temporaries: list[tuple[str, Path]] = []  # (temporary, target)
        self.in_place: list[tuple[Path, str, object]] = []  # (target, mode, buffer)

    def commit(self):
        for path, mode, buffer in self.in_place:  # devices and pipes first: a failure leaves no file renamed
            with _named(path):
                with open(path, mode) as file:
                    file.write(buffer.getvalue())
        for temporary, path in self.temporaries:
            os.replace(temporary, path)

    def discard(self):
        for temporary, _ in self.temporaries:
            Path(temporary).unlink(missing_ok=True)


_OUTPUT_SET: _OutputSet | None = None


@contextmanager
def written_together():
    """Commit every :func:`atomic_open` of the block together: regular files go to temporaries, devices and
    pipes to memory; at the end the devices and pipes are written in place, then the files renamed, so a
    failure anywhere leaves none of the outputs (and its message names the path). Nested blocks join the
    outermost."""
    global _OUTPUT_SET
    if _OUTPUT_SET is not None:
        yield
        return
    _OUTPUT_SET = outputs = _OutputSet()
    try:
        yield
        outputs.commit()
    except BaseException:
        outputs.discard()
        raise
    finally:
        _OUTPUT_SET = None


@contextmanager
def _named(path):
    """An OSError raised in the block re-raised with ``path`` as its file name (ENOSPC names no file)."""
    try:
        yield
    except OSError as error:
        if error.filename is not None or error.errno is None:
            raise
        raise OSError(error.errno, error.strerror or str(error), str(path)) from error


@contextmanager
def atomic_open(path, mode="w"):
    """Open a temporary file beside ``path``; on success it replaces ``path``, on error it vanishes.

    Temporary files of earlier writes of ``path`` whose process was killed are deleted first. A device
    or a pipe is opened and written in place instead: it is never replaced. Inside
    :func:`written_together` the rename (and the device's write) waits for the block's end.
    """
    import io

    path = Path(path)
    pending = _OUTPUT_SET
    if is_special(path):
        if pending is None:
            with _named(path), open(path, mode) as file:
                yield file
            return
        buffer = io.BytesIO() if "b" in mode else io.StringIO()
        yield buffer
        pending.in_place.append((path, mode, buffer))
        return
    _remove_stale_temporaries(path)
    prefix = f".{path.name}{TEMPORARY_TAG}{os.getpid()}-"
    with _named(path):
        fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        with _named(path), os.fdopen(fd, mode) as file:
            yield file
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # as a plainly created file, not mkstemp's 0600
        if pending is None:
            os.replace(temporary, path)
        else:
            pending.temporaries.append((temporary, path))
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


def json_text(data):
    """``data`` as indented JSON text ending in a newline, NaN and infinities written as null (strict JSON)."""

    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {key: clean(v) for key, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(data), indent=2) + "\n"


def write_json(path, data):
    """Write :func:`json_text` atomically."""
    with atomic_open(Path(path), "w") as file:
        file.write(json_text(data))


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


def _is_text(head):
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(c >= 32 or c in b"\t\r\n" for c in head)


def open_npz(path, expected):
    """An open ``.npz`` archive (use it in a ``with``), or a FileFormatError saying ``expected``."""
    with open(path, "rb") as file:  # FileNotFoundError as it is
        head = file.read(6)
    if not head.startswith((b"PK", b"\x93NUMPY")):
        kind = "a pickle" if head.startswith(b"\x80") else "text" if _is_text(head) else "another kind of file"
        what = "it is empty" if not head else f"its first bytes read as {kind}"
        raise FileFormatError(f"{path}: not an .npz archive ({what}); expected {expected}")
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
        what = "integers" if set(kinds) <= set("iu") else "real numbers"
        raise FileFormatError(f"{path}: `{key}` must hold {what}, got dtype {value.dtype}")
    return value
