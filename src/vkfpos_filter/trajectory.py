"""A trajectory: timestamped poses, optionally with covariances and filter diagnostics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ._files import atomic_savez

if TYPE_CHECKING:
    from ._typing import PathLike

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
    noise : vkfpos_filter.noise.NoiseScales or None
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
        n = len(self.timestamps)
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
