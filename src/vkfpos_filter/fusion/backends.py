"""The two implementations of the sequence loops, and which one a call runs.

Each compiled kernel (:mod:`vkfpos_filter._kernels`) mirrors a numpy reference and is tested against
it to 1e-10 (``tests/kernels/test_kernels.py``). numba compiles the kernels the first time they run, about
14 s on two cores, and caches them for later processes; even cached, a process pays about 0.8 s to
import numba and load them, while the references take about 0.5 ms a sequence-step forward and 0.4 ms a
frame smoothed. Both costs are paid once and the work is not known in advance, so a process follows the
ski-rental rule: it runs the references for its first WARM_BUDGET sequence-steps of forward passes and
smoothing (about what loading the cached kernels costs) without touching numba, and then, where the
kernels have a compiled copy, the kernels; where they have none it goes on in numpy up to NUMPY_BUDGET
steps (about 2 s) before compiling. A call that knows it will run more than the budget left (``choose(steps)``)
takes the kernels at once. A short job (one 300-frame recording) never imports numba, a first
demo or test never waits for the compiler, and a longer job pays at most those 0.8 s (2 s where the
kernels compile) more than it would have with the kernels straight away. The results agree to 1e-10 either way.

The environment variable ``VKFPOS_KERNELS`` = ``compiled`` or ``numpy`` forces one of them (``auto``,
the default, chooses as above); the constant-velocity prior (an APR alone) is chosen the same way. The
steps of :class:`vkfpos_filter.localization.localizer.Localizer` always run compiled (``Localizer.warm_up`` compiles
them before a live loop starts).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .. import _kernels
from ..errors import InputError
from ..filtering import constant_velocity
from ..filtering.ekf import FixedNoiseEKF
from ..filtering.forward import forward_pass
from ..filtering.smoother import rts_smooth
from ..lie import _se3
from ..lie.gaussian import tangent_covariance
from ..noise import residuals

if TYPE_CHECKING:
    from collections.abc import Callable

    from .options import FilterOptions

__all__ = ["Backend", "choose", "online", "compiled_backend", "numpy_backend", "ProcessBudget", "PROCESS",
           "announce", "log_compiling", "WARM_BUDGET", "NUMPY_BUDGET", "CHOICES", "ANNOUNCE"]  # fmt: skip

#: Sequence-steps of forward passes and smoothing that a process runs in numpy before it looks at the
#: kernels (about 0.8 s in numpy: what importing numba and loading the cached kernels cost).
WARM_BUDGET = 1500
#: Sequence-steps in all that it runs in numpy where the kernels are not compiled (about 2 s; compiling
#: takes 14 s).
NUMPY_BUDGET = 4000
#: Values of VKFPOS_KERNELS.
CHOICES = ("auto", "compiled", "numpy")


def log_compiling() -> None:
    """The library's notice that the kernels are about to compile: one warning of the ``vkfpos_filter``
    logger (on stderr where the application configured no logging)."""
    logging.getLogger("vkfpos_filter").warning(
        "compiling the filter kernels once (15-40 s by the CPU; cached in %s for later runs)", _kernels.cache_dir()
    )


#: Called with no arguments just before a call compiles the kernels, once a process (:func:`log_compiling`
#: by default; the command line prints its own line; None says nothing).
ANNOUNCE: Callable[[], None] | None = log_compiling


class Backend(NamedTuple):
    """One implementation of the loops that :mod:`vkfpos_filter.fusion.sequences` runs, all batch-major (B, ...).

    Attributes
    ----------
    name : {"compiled", "numpy", "auto"}
        "auto": numpy, then compiled (see the module's docstring).
    pose_inputs : callable
        (pose (B, M, 6), variances (B, M, 2 | 6)) -> poses (B, M, 4, 4), tangent covariances (B, M, 6, 6).
    adjoint_inverse : callable
        Poses (B, M, 4, 4) -> Ad(U^-1) (B, M, 6, 6).
    vector_forward : callable
        (apr, valid, rpr, options, keep_priors) -> ForwardPass, on the pose vectors and scaled variances
        of vkfpos_filter.fusion.sequences's _Inputs (priors None unless kept).
    tangent_forward : callable
        (Z, R, valid, U, Q, options) -> ForwardPass with the priors, on tangent inputs of any covariance
        structure.
    rts_smooth : callable
        :func:`vkfpos_filter.filtering.smoother.rts_smooth`.
    cross_covariances, residual_ratios, log_likelihood : callable
        The E-step of the learned noise (:mod:`vkfpos_filter.noise.scales`).
    cv_forward : callable
        :func:`vkfpos_filter.filtering.constant_velocity.cv_forward` (an APR alone).
    """

    name: str
    pose_inputs: Callable
    adjoint_inverse: Callable
    vector_forward: Callable
    tangent_forward: Callable
    rts_smooth: Callable
    cross_covariances: Callable
    residual_ratios: Callable
    log_likelihood: Callable
    cv_forward: Callable


def _reinit_after(options: FilterOptions) -> int:
    return -1 if options.reinit_after is None else int(options.reinit_after)


def compiled_backend() -> Backend:
    """The numba kernels (compiled on their first call, then cached)."""
    from .._kernels import noise as compiled_noise
    from .._kernels.constant_velocity import cv_forward
    from .._kernels.ekf import compiled_forward_pass, tangent_forward
    from .._kernels.lie import adjoint_inverse, pose_inputs
    from .._kernels.smoother import rts_smooth as compiled_rts_smooth

    def tangent(Z, R, valid, U, Q, options):
        return tangent_forward(Z, R, valid, U, Q, options.threshold, _reinit_after(options), int(options.iterations))

    return Backend("compiled", pose_inputs, adjoint_inverse, compiled_forward_pass, tangent, compiled_rts_smooth,
                   compiled_noise.cross_covariances, compiled_noise.residual_ratios, compiled_noise.log_likelihood,
                   cv_forward)  # fmt: skip


def _numpy_pose_inputs(pose, variances):
    per_axis = np.repeat(variances, 3, axis=-1) if variances.shape[-1] == 2 else variances
    return _se3.from_pose_vector(pose), tangent_covariance(pose, per_axis[..., :, None] * np.eye(6))


def _numpy_adjoint_inverse(U):
    return _se3.adjoint(_se3.inverse(U))


def _numpy_tangent_forward(Z, R, valid, U, Q, options):
    def make_filter():
        return FixedNoiseEKF(gate=options.gate, reinit_after=options.reinit_after, iterations=options.iterations)

    return forward_pass(make_filter, Z, R, valid, U, Q)


def _numpy_vector_forward(apr, valid, rpr, options, keep_priors):
    passed = _numpy_tangent_forward(*_numpy_pose_inputs(*apr), valid, *_numpy_pose_inputs(*rpr), options)
    return passed if keep_priors else passed._replace(X_prior=None, P_prior=None)


def numpy_backend() -> Backend:
    """The numpy references the kernels are tested against."""
    return Backend("numpy", _numpy_pose_inputs, _numpy_adjoint_inverse, _numpy_vector_forward,
                   _numpy_tangent_forward, rts_smooth, residuals.cross_covariances, residuals.residual_ratios,
                   residuals.log_likelihood, constant_velocity.cv_forward)  # fmt: skip


def _forced() -> str:
    choice = os.environ.get("VKFPOS_KERNELS", "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise InputError(f"VKFPOS_KERNELS={choice!r}: expected one of {', '.join(CHOICES)}")
    return choice


@dataclass
class ProcessBudget:
    """A process's state in the choice (the module's docstring): the sequence-steps the numpy references may
    still run, whether it has looked at the kernels' cache, and whether ANNOUNCE was called.

    :data:`PROCESS` is this process's; a test or an embedding application may set it to another (a
    process that has spent its budget: ``ProcessBudget(numpy_left=0, checked=True)``)."""

    numpy_left: int = WARM_BUDGET
    checked: bool = False
    announced: bool = False

    def look(self, steps: int) -> None:
        """Where ``steps`` exceed what is left, look at the kernels' cache once: where they are cold, the
        budget grows to NUMPY_BUDGET."""
        if steps > self.numpy_left and not self.checked:
            self.checked = True
            if _kernels.cold():
                self.numpy_left += NUMPY_BUDGET - WARM_BUDGET


#: This process's budget (:class:`ProcessBudget`).
PROCESS = ProcessBudget()


def announce(cold: Callable[[], bool] | None = None) -> None:
    """Call ANNOUNCE where ``cold()`` (:func:`vkfpos_filter._kernels.cold` by default) says that kernels are
    about to compile, once a process."""
    if ANNOUNCE is not None and not PROCESS.announced and (cold or _kernels.cold)():
        PROCESS.announced = True
        ANNOUNCE()


def _compiled_now() -> Backend:
    """The kernels, with ANNOUNCE called first if they are about to compile (once a process)."""
    announce()
    return compiled_backend()


def _tiered() -> Backend:
    """The numpy references while this process has budget left (the module's docstring), then the
    kernels; the Lie maps of the inputs stay in numpy (vectorized there)."""
    numpy = numpy_backend()

    def pick(steps):
        PROCESS.look(steps)
        if steps <= PROCESS.numpy_left:
            PROCESS.numpy_left -= steps
            return numpy
        PROCESS.numpy_left = 0
        return _compiled_now()

    def vector_forward(apr, valid, rpr, options, keep_priors):
        return pick(valid.size).vector_forward(apr, valid, rpr, options, keep_priors)

    def tangent_forward(Z, R, valid, U, Q, options):
        return pick(valid.size).tangent_forward(Z, R, valid, U, Q, options)

    def smooth(X, P, X_prior, P_prior, F, Q):
        return pick(int(np.prod(X.shape[:-2]))).rts_smooth(X, P, X_prior, P_prior, F, Q)  # sequences x frames

    def cv_forward(Z, R, valid, dt, acceleration, **run):
        return pick(valid.size).cv_forward(Z, R, valid, dt, acceleration, **run)

    def e_step():  # vectorized in numpy (microseconds a frame there): costs no budget
        return numpy if PROCESS.numpy_left else compiled_backend()

    def cross_covariances(*args):
        return e_step().cross_covariances(*args)

    def residual_ratios(*args):
        return e_step().residual_ratios(*args)

    def log_likelihood(*args):
        return e_step().log_likelihood(*args)

    return Backend("auto", numpy.pose_inputs, numpy.adjoint_inverse, vector_forward, tangent_forward, smooth,
                   cross_covariances, residual_ratios, log_likelihood, cv_forward)  # fmt: skip


def choose(steps: int = 0) -> Backend:
    """The implementation for one call of the sequence functions (see the module's docstring); ``steps``:
    sequence-steps the call is known to run at least (a filter over B sequences of N frames: B N). Where
    they exceed the budget left, the kernels are taken at once: an adaptive filter over a long recording
    would otherwise spend the budget in its first refits' many small passes."""
    choice = _forced()
    if choice == "numpy":
        return numpy_backend()
    PROCESS.look(steps)
    if steps > PROCESS.numpy_left:
        PROCESS.numpy_left = 0
    if choice == "compiled" or not PROCESS.numpy_left:
        return _compiled_now()
    return _tiered()


def online() -> Backend:
    """The implementation for a filter that runs as long as its source does (the Localizer's refits and
    take-ups): the kernels (compiled or loaded once, at its warm-up), unless VKFPOS_KERNELS=numpy."""
    return numpy_backend() if _forced() == "numpy" else _compiled_now()
