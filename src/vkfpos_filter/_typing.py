"""Type aliases of the public signatures (for type checkers; nothing here runs at import of the verbs)."""

from __future__ import annotations

import os
from collections.abc import Sequence as _Sequence
from typing import TYPE_CHECKING, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from .predictions import Predictions

__all__ = ["ArrayLike", "NDArray", "FloatArray", "PathLike", "PredictionsBatch"]

#: float64 arrays, the library's results.
FloatArray = NDArray[np.float64]
#: A file or folder.
PathLike = Union[str, "os.PathLike[str]"]
#: One Predictions, or a list of equally long ones (a batch).
PredictionsBatch = Union["Predictions", _Sequence["Predictions"]]
