"""The :class:`vkfpos_filter.localization.localizer.Localizer`'s arguments, checked before any frame: the fixed-lag
window's memory and where the relative poses come from."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from ..errors import InputError
from ..vision.camera import Camera, checked_distortion, checked_intrinsics

if TYPE_CHECKING:
    from .._typing import ArrayLike
    from ..networks.onnx_models import Models

__all__ = ["check_lag", "chosen_rpr", "rpr_source", "RPR_SOURCES", "WINDOW_BYTES_PER_FRAME"]

#: Where relative poses can come from: the models' RPR, the geometry of each pair, or none (the
#: constant-velocity prior).
RPR_SOURCES = ("network", "geometric", "none")


#: Bytes of state the fixed-lag smoother keeps a frame of its window (the filter's pose, covariance,
#: prediction, Jacobian, noise and gain, twice over in a mirrored ring, and the smoothed results).
WINDOW_BYTES_PER_FRAME = 4096


def check_lag(lag: object) -> None:
    """An InputError unless ``lag`` is a whole number >= 0 whose fixed-lag window fits in the memory
    available (with the figures)."""
    if isinstance(lag, bool) or not isinstance(lag, int | float) or int(lag) != lag or lag < 0:
        raise InputError(f"`lag` must be a whole number >= 0, got {lag!r}")
    try:
        available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not told: no bound
        return
    need = (lag + 2) * WINDOW_BYTES_PER_FRAME
    if need > available:
        raise InputError(f"`lag` {lag} keeps a window of about {need / 2**30:.3g} GiB; {available / 2**30:.3g} GiB "
                         "of memory are available")  # fmt: skip


def chosen_rpr(models: Models, rpr: str | None, *, flag: str = "`rpr`", source: str = "the models") -> str:
    """Where the relative poses come from, the rule every entry point follows: ``rpr`` where given (one of
    RPR_SOURCES), else the models' RPR where they have one and none (the constant-velocity prior) where
    they do not. An InputError naming ``flag`` (the argument as the caller spells it) and ``source`` (the
    models) for another value, or for "network" with models that have no RPR."""
    choice = rpr or ("network" if models.has_rpr else "none")
    if choice not in RPR_SOURCES:
        raise InputError(f"{flag} must be 'network', 'geometric' or 'none', got {rpr!r}")
    if choice == "network" and not models.has_rpr:
        raise InputError(f"{source}: {flag} is 'network' but the models have no RPR (rpr or rpr_head): use "
                         "'geometric' or 'none'")  # fmt: skip
    return choice


def rpr_source(models: Models, rpr: str | None, intrinsics: ArrayLike | Camera | None) -> tuple[str, Camera | None]:
    """The Localizer's ``rpr`` (:func:`chosen_rpr`) and ``intrinsics`` (K, or a Camera with the lens
    distortion) checked: (rpr, the camera or None)."""
    rpr = chosen_rpr(models, rpr)
    if rpr != "geometric":
        return rpr, None
    camera = intrinsics if isinstance(intrinsics, Camera) else Camera(intrinsics)  # type: ignore[arg-type]
    if camera.K is None:
        raise InputError("rpr='geometric' needs `intrinsics`, a finite (3, 3) K")
    K = checked_intrinsics(camera.K, "`intrinsics`")
    distortion = None if camera.distortion is None else checked_distortion(camera.distortion, "`intrinsics`")
    return rpr, Camera(K, distortion)
