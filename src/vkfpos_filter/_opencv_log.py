"""OpenCV's log held back for a block whose failure the caller reports in one line (its own warnings on a
corrupt file, its errors on a device that does not open), on OpenCV 4 (``cv2.setLogLevel``) and 5
(``cv2.utils.logging``) alike."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import cv2

__all__ = ["errors_only"]

#: OpenCV's LOG_LEVEL_SILENT and LOG_LEVEL_ERROR, the same numbers in 4 and 5.
_LOG_LEVEL_SILENT, _LOG_LEVEL_ERROR = 0, 2


def _level_functions():
    try:
        from cv2.utils import logging as cv_logging  # OpenCV 5
    except ImportError:
        return cv2.getLogLevel, cv2.setLogLevel  # OpenCV 4
    return cv_logging.getLogLevel, cv_logging.setLogLevel


@contextmanager
def errors_only(quiet: bool = True, *, silent: bool = False) -> Iterator[None]:
    """Within the block OpenCV logs errors only (nothing where ``silent``), where ``quiet``; its level is
    restored after."""
    get, put = _level_functions()
    level = get()
    if quiet:
        put(_LOG_LEVEL_SILENT if silent else _LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        put(level)
