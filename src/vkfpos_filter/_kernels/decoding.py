"""The decoding of one frame's network outputs, compiled: the mirror of
:class:`vkfpos_filter.networks.preprocessing.Decoder` (``tests/kernels/test_kernels.py`` checks it against it
bit for bit)."""

import numpy as np
from numba import njit


@njit(cache=True)
def decode_row_into(raw_pose, raw_log_var, scale, offset, shift, low, high, pose, log_var):
    """One row of raw outputs, pose (6,) and log_var (w,), into pose (6,) and log_var (W,) float64, where
    W = w, or 6 for a block output made per axis: pose = scale raw + offset, log_var = raw + shift clipped to
    [low, high] (scale, offset (6,); shift, low, high (W,)). Returns the number of values clipped, or -1 where
    a raw value is not finite (then the results are undefined)."""
    for i in range(6):
        if not np.isfinite(raw_pose[i]):
            return -1
        pose[i] = scale[i] * raw_pose[i] + offset[i]
    repeat = log_var.shape[0] // raw_log_var.shape[0]
    clipped = 0
    for i in range(log_var.shape[0]):
        raw = raw_log_var[i // repeat]
        if not np.isfinite(raw):
            return -1
        value = raw + shift[i]
        if value < low[i]:
            value = low[i]
            clipped += 1
        elif value > high[i]:
            value = high[i]
            clipped += 1
        log_var[i] = value
    return clipped
