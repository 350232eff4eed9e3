"""The causal refit schedule: when the adaptive filter learns its noise factors, and from when it uses them.

A refit at frame c learns on frames 0 .. c - 1 (c = 40, 80, 160, ...: :func:`refit_frames`), and its
factors are used from the take-up frame c + c / 8 on (:func:`take_up_frame`: 45, 90, 180, ...) until the
next take-up. The schedule is written here once and driven in two forms:

- whole sequences (:func:`vkfpos_filter.fusion.adaptive.adaptive_forward` and the constant-velocity path of
  :mod:`vkfpos_filter.fusion.sequences`) run it through :func:`scheduled_fits`: spans of frames
  (:func:`causal_spans`) and the fit each span uses;
- step filters (:class:`vkfpos_filter.fusion.adaptive.EKF` and
  :class:`vkfpos_filter.localization.localizer.Localizer`) meet it a frame at a time through
  :class:`CausalRefits`, which starts each refit at its refit frame, in the step or on a thread, and hands
  what it learned back at its take-up frame.

Both forms give every frame the same factors, so the offline filter, the step filter and the Localizer give
the same estimates on the same inputs.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ["refit_frames", "take_up_frame", "taken_up_at", "causal_spans", "scheduled_fits", "CausalRefits",
           "FIRST_REFIT", "FIRST_TAKE_UP"]  # fmt: skip

#: The causal adaptive filter first learns its noise factors after this many frames (then at 2x, 4x, ...).
FIRST_REFIT = 40


def refit_frames(N: int) -> list[int]:
    """The frames c at which the causal adaptive filter learns its factors anew, on frames 0 .. c - 1:
    40, 80, 160, ... whose take-up (:func:`take_up_frame`) is a frame of the N."""
    frames: list[int] = []
    while take_up_frame(frames[-1] * 2 if frames else FIRST_REFIT) < N:
        frames.append(frames[-1] * 2 if frames else FIRST_REFIT)
    return frames


def take_up_frame(c: int) -> int:
    """The frame from which the factors learned on frames 0 .. c - 1 are used: c + c // 8."""
    return c + c // 8


#: The first frame filtered with learned factors.
FIRST_TAKE_UP = take_up_frame(FIRST_REFIT)


def taken_up_at(k: int) -> int | None:
    """The refit frame c whose factors frame k takes up (:func:`take_up_frame`), or None."""
    frames = refit_frames(k + 1)
    return frames[-1] if frames and take_up_frame(frames[-1]) == k else None


def causal_spans(valid: np.ndarray) -> list[tuple[int, int, int]]:
    """The causal schedule of a batch whose APR valid is (B, N): (lo, hi, c) for each span of frames
    lo .. hi - 1, filtered with what a refit on frames 0 .. c - 1 learns (c = 0: with the factors before,
    at the start or while some sequence has no APR in frames 0 .. c - 1)."""
    N = valid.shape[1]
    refits = refit_frames(N)
    bounds = [0] + [take_up_frame(c) for c in refits] + [N]
    learned = [0] + [c if valid[:, :c].any(axis=1).all() else 0 for c in refits]
    return list(zip(bounds[:-1], bounds[1:], learned, strict=True))


def scheduled_fits(valid: np.ndarray, learn: Callable[[int, Any], Any], fit: Any) -> list[tuple[int, int, Any]]:
    """The schedule of a whole batch (APR valid (B, N)) run: (lo, hi, the fit frames lo .. hi - 1 use) for
    each span of :func:`causal_spans`, ``learn(c, last fit)`` at each refit frame c, ``fit`` before the first
    (the refits read the inputs only, so they all run before any pass)."""
    fits = []
    for lo, hi, c in causal_spans(valid):
        if c:
            fit = learn(c, fit)
        fits.append((lo, hi, fit))
    return fits


class CausalRefits:
    """The schedule a frame at a time: at each refit frame c, ``learn(prepare(c))`` starts (in the step, or
    on a thread with ``background``), and at c's take-up frame :meth:`frame` returns what it learned.

    ``prepare(c)`` (the identity by default) runs in the step and takes what the refit reads of the frames
    before c, so that a thread's result does not depend on when it runs; with ``background`` the estimates
    are then those of the in-step schedule whenever the thread finishes. Between the two frames
    :meth:`done` tells whether the result is ready, and :meth:`advance` replaces it by a later form of it
    (the Localizer steps a finished refit's state through the frames that came since, so that its take-up
    has none left to filter).

    The refit thread runs the compiled kernels on itself alone (``numba.set_num_threads(1)``, which numba
    keeps per thread): the kernels are parallel over a batch's sequences, and a step filter's batch is one
    sequence, so the results are the same, the other cores are left to the steps, and no parallel region
    opens beside the step's own work (the networks' sessions).
    """

    def __init__(
        self, learn: Callable[[Any], Any], *, prepare: Callable[[int], Any] | None = None, background: bool = False
    ) -> None:
        self.learn, self.prepare, self.background = learn, prepare or (lambda c: c), bool(background)
        self.next_refit = FIRST_REFIT
        self.pending: tuple[int, Any] | None = None  # (take-up frame, a thread's Future or the result)
        self._worker: ThreadPoolExecutor | None = None

    def frame(self, k: int) -> Any:
        """Frame k has come: what a refit learned where k is its take-up frame (None otherwise); the refit
        of k starts where k is a refit frame. Frames come in order, 0, 1, 2, ..."""
        learned = None
        if self.pending is not None and self.pending[0] == k:
            learned, self.pending = self.result(), None
        if k == self.next_refit:
            self.next_refit *= 2
            work = self.prepare(k)
            if self.background:
                self._worker = self._worker or ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="vkfpos-refit", initializer=_kernels_on_one_thread
                )
                self.pending = (take_up_frame(k), self._worker.submit(self.learn, work))
            else:
                self.pending = (take_up_frame(k), self.learn(work))
        return learned

    def due(self, k: int) -> bool:
        """Whether frame k is the take-up frame of the refit under way."""
        return self.pending is not None and self.pending[0] == k

    def done(self) -> bool:
        """Whether a refit is under way and its result is ready."""
        return self.pending is not None and (not isinstance(self.pending[1], Future) or self.pending[1].done())

    def result(self, timeout: float | None = None) -> Any:
        """The refit under way's result (waiting for its thread up to ``timeout`` s)."""
        if self.pending is None:
            return None
        job = self.pending[1]
        return job.result(timeout) if isinstance(job, Future) else job

    def advance(self, result: Any) -> None:
        """Replace the result of the refit under way by ``result`` (what it became since)."""
        if self.pending is not None:
            self.pending = (self.pending[0], result)


def _kernels_on_one_thread() -> None:
    """Run this thread's compiled kernels on itself alone (numba's thread count is per thread)."""
    import numba

    numba.set_num_threads(1)
