"""A trajectory: timestamped poses, optionally with covariances and filter diagnostics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._files import atomic_savez
from ..errors import InputError

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = ["Trajectory"]


def time_span(timestamps):
    """'N frames, t0-t1 s' of timestamps (N,), for the short reprs."""
    n = len(timestamps)
    return f"{n} frames" + (f", {timestamps[0]:.3f}-{timestamps[-1]:.3f} s" if n else "")


@dataclass(repr=False)
class Trajectory:
    """Poses with covariances over time.

    Attributes
    ----------
    timestamps : ndarray of shape (N,)
        Seconds.
    poses : ndarray of shape (N, 4, 4)
        T_wc.
    covs : ndarray of shape (N, 6, 6) or None
        Covariances in the right tangent (rho, theta).
    nis : ndarray of shape (N,)
        NIS of each frame's APR update (NaN where there was none).
    accepted : ndarray of bool, shape (N,)
        Whether each frame's APR update was applied.
    noise : vkfpos_filter.noise.em.NoiseScales or None
        The factors on the networks' covariances learned with ``noise="adaptive"`` (for a causal filter,
        those learned last).
    """

    timestamps: np.ndarray
    poses: np.ndarray
    covs: np.ndarray | None = None
    nis: np.ndarray | None = None
    accepted: np.ndarray | None = None
    noise: object = None

    def __post_init__(self):
        try:
            self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
            self.poses = np.asarray(self.poses, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise InputError(f"Trajectory: `timestamps` and `poses` must be arrays of numbers ({error})") from error
        n = len(self.timestamps) if self.timestamps.ndim else -1
        if self.timestamps.shape != (n,) or self.poses.shape != (n, 4, 4):
            raise InputError(f"Trajectory: `timestamps` (N,) and `poses` (N, 4, 4) of one length, got shapes "
                             f"{self.timestamps.shape} and {self.poses.shape}")  # fmt: skip
        if n > 1 and not np.all(np.diff(self.timestamps) >= 0):
            k = int(np.flatnonzero(np.diff(self.timestamps) < 0)[0]) + 1
            raise InputError(f"Trajectory: `timestamps` decrease at frame {k}")
        if self.covs is not None and np.shape(self.covs) != (n, 6, 6):
            raise InputError(f"Trajectory: `covs` must have shape ({n}, 6, 6), got {np.shape(self.covs)}")
        if self.nis is None:
            self.nis = np.full(n, np.nan)
        if self.accepted is None:
            self.accepted = np.zeros(n, bool)

    def __len__(self):
        return len(self.timestamps)

    def __repr__(self):
        parts = [time_span(self.timestamps), "with covariances" if self.covs is not None else "no covariances"]
        if self.nis is not None and np.isfinite(self.nis).any():
            parts.append(f"{int(np.sum(self.accepted))} APR updates accepted")
        if self.noise is not None:
            parts.append(f"noise {type(self.noise).__name__}")
        return f"Trajectory({', '.join(parts)})"

    def save_npz(self, path: PathLike) -> None:
        """Write keys timestamps (N,), pose (N,4,4), cov (N,6,6), nis (N,), accepted (N,), atomically."""
        arrays = {"timestamps": self.timestamps, "pose": self.poses, "nis": self.nis, "accepted": self.accepted}
        if self.covs is not None:
            arrays["cov"] = self.covs
        atomic_savez(path, arrays)
