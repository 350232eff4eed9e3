"""The images the library takes: RGB uint8 (H, W, 3), checked at the boundary."""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["checked_rgb"]


def checked_rgb(image: object, name: str = "image") -> np.ndarray:
    """``image`` as RGB uint8 (H, W, 3). Grey (H, W) or (H, W, 1) is repeated into three channels and RGBA
    (H, W, 4) loses its alpha (views or small copies; the caller's array is not changed). Anything else, a
    float image (NaN or not) among them, is an InputError naming ``name`` and saying what was expected."""
    try:
        array = np.asarray(image)
    except (TypeError, ValueError) as error:
        raise InputError(f"`{name}` must be an RGB uint8 array (H, W, 3), got {type(image).__name__}") from error
    if array.dtype != np.uint8:
        raise InputError(f"`{name}` must be RGB uint8 (H, W, 3), got dtype {array.dtype}: convert it to 0-255 uint8 "
                         "(a float image in [0, 1]: (255 * image).round().astype(np.uint8))")  # fmt: skip
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    if array.ndim == 2:
        array = np.repeat(array[:, :, None], 3, axis=2)
    elif array.ndim == 3 and array.shape[2] == 4:
        array = array[:, :, :3]
    if array.ndim != 3 or array.shape[2] != 3 or min(array.shape[:2]) < 1:
        raise InputError(f"`{name}` must be RGB uint8 (H, W, 3) (grey (H, W) and RGBA (H, W, 4) are converted), "
                         f"got shape {array.shape}")  # fmt: skip
    return array
