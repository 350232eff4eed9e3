"""Type aliases of the public signatures (for type checkers; nothing here runs at import of the verbs)."""

from __future__ import annotations

import os
from typing import Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ArrayLike", "NDArray", "FloatArray", "PathLike"]

#: float64 arrays, the library's results.
FloatArray = NDArray[np.float64]
#: A file or folder.
PathLike = Union[str, "os.PathLike[str]"]
