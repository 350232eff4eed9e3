"""Input checks shared by the numeric modules, and the batched matrix helpers their equations use."""

from __future__ import annotations

import numpy as np

from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from . import _se3, _so3


def as_float_array(x: ArrayLike, name: str, trailing: tuple[int, ...]) -> FloatArray:
    """Return ``x`` as a float64 array after checking its trailing shape and values.

    Parameters
    ----------
    x : array_like
        The user's input.
    name : str
        Argument name used in error messages.
    trailing : tuple of int
        Required trailing shape, e.g. ``(3,)`` or ``(4, 4)``.

    Raises
    ------
    InputError
        If the trailing shape differs, the dtype is not numeric, or a value is
        NaN or infinite.
    """
    try:
        array = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(f"`{name}` must be a numeric array, got {type(x).__name__}") from error
    k = len(trailing)
    if array.ndim < k or array.shape[array.ndim - k :] != tuple(trailing):
        expected = "(..., " + ", ".join(str(n) for n in trailing) + ")"
        raise InputError(f"expected `{name}` to have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise InputError(f"`{name}` contains NaN or inf (first at index {tuple(int(i) for i in bad)})")
    return array


#: Batch elements per chunk in :func:`map_chunks`: temporaries stay in the CPU cache.
CHUNK = 4096


def map_chunks(f, x: FloatArray, trailing_in: tuple[int, ...], trailing_out: tuple[int, ...]) -> FloatArray:
    """Apply an elementwise-over-batch function ``f`` to ``x`` chunk by chunk.

    ``f`` maps (n, *trailing_in) to (n, *trailing_out). Large batches are cut into
    chunks of ``CHUNK`` elements, which keeps numpy's temporaries in cache and
    makes the closed-form Lie maps several times faster on 10^5 elements.
    """
    batch: tuple[int, ...] = tuple(x.shape[: x.ndim - len(trailing_in)])
    flat = x.reshape((-1,) + tuple(trailing_in))
    n = len(flat)
    if n <= CHUNK:
        return f(flat).reshape(batch + tuple(trailing_out))
    out = np.empty((n,) + tuple(trailing_out))
    for start in range(0, n, CHUNK):
        out[start : start + CHUNK] = f(flat[start : start + CHUNK])
    return out.reshape(batch + tuple(trailing_out))


def as_rotation(R: ArrayLike, name: str = "R", tol: float | None = None) -> FloatArray:
    """``R`` as float64 rotation matrices (..., 3, 3), or an InputError naming ``name`` and the first bad index."""
    tol = _so3.ROTATION_TOL if tol is None else tol
    R = as_float_array(R, name, (3, 3))
    valid = _so3.is_rotation(R, tol)
    if not np.all(valid):
        bad = tuple(int(i) for i in np.argwhere(~np.atleast_1d(valid))[0]) if R.ndim > 2 else ()
        raise InputError(
            f"`{name}` is not a rotation matrix (|R^T R - I| <= {tol:g} and det(R) = +1 expected)"
            f"{' at index ' + str(bad) if bad else ''}; use so3.project to repair it"
        )
    return R


def as_pose(T: ArrayLike, name: str = "T", tol: float | None = None) -> FloatArray:
    """``T`` as float64 rigid transforms (..., 4, 4), or an InputError naming ``name`` and the first bad index."""
    tol = _so3.ROTATION_TOL if tol is None else tol
    T = as_float_array(T, name, (4, 4))
    valid = _se3.is_pose(T, tol)
    if not np.all(valid):
        where = f" at index {tuple(int(i) for i in np.argwhere(~valid)[0])}" if T.ndim > 2 else ""
        raise InputError(
            f"`{name}` is not a rigid transform{where}: expected [[R, t], [0, 0, 0, 1]] with R a rotation "
            f"(|R^T R - I| <= {tol:g}, det +1); use se3.from_rotation_translation(so3.project(R), t) to repair it"
        )
    return T


def transpose(A: np.ndarray) -> np.ndarray:
    """A^T of each matrix of a batch (..., n, m): a view."""
    return np.swapaxes(A, -1, -2)


def symmetric(P: np.ndarray) -> np.ndarray:
    """(P + P^T) / 2 of each matrix of a batch (..., n, n)."""
    return 0.5 * (P + transpose(P))
