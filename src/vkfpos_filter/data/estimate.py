"""What the :class:`~vkfpos_filter.localization.localizer.Localizer` returns for each frame."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Estimate"]


class Estimate(NamedTuple):
    """The estimate of one frame (a named tuple: cheap to make at every frame).

    Attributes
    ----------
    index : int
        Frame number, from 0 (since the last ``reset``).
    timestamp : float
        Seconds, as given to ``step``.
    pose : ndarray of shape (4, 4)
        T_wc.
    cov : ndarray of shape (6, 6)
        Covariance in the right tangent (rho, theta).
    accepted : bool
        Whether this frame's APR update passed the gate.
    nis : float
        Its NIS (NaN without an update).
    lagged : Estimate or None
        With ``lag=L``: the smoothed estimate of frame ``index - L`` (None for the first L frames).
    """

    index: int  # type: ignore[assignment]  # (shadows tuple.index, as the field a user reads)
    timestamp: float
    pose: np.ndarray
    cov: np.ndarray
    accepted: bool
    nis: float
    lagged: Estimate | None = None

    def __repr__(self) -> str:
        t = self.pose[:3, 3]
        lagged = "" if self.lagged is None else f", lagged=frame {self.lagged.index}"
        return (
            f"Estimate(index={self.index}, timestamp={self.timestamp:.6f}, position=[{t[0]:.4f}, {t[1]:.4f}, "
            f"{t[2]:.4f}], sigma_t={np.sqrt(np.trace(self.cov[:3, :3])):.4f} m, accepted={self.accepted}{lagged})"
        )
