"""The filter's options, owned by one frozen object that the sequence functions, ``localize`` and the
command line all take (the command line derives its flags and their defaults from it)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from ..data.motion_prior import DEFAULT_MAX_SPEED
from ..errors import InputError
from ..filtering.constant_velocity import DEFAULT_ACCELERATION
from ..filtering.forward import DEFAULT_GATE, DEFAULT_REINIT_AFTER, check_count, check_policy, gate_threshold
from ..lie.gaussian import variance_scale
from ..noise.em import DEFAULT_EM_ITERATIONS

__all__ = ["FilterOptions", "ESTIMATORS", "NOISE_MODES"]

#: The forward filters: the compiled EKF, or the unscented filter built on filterpy.
ESTIMATORS = ("ekf", "ukf")
#: Noise models: the networks' covariances as given, or with factors learned from the data.
NOISE_MODES = ("fixed", "adaptive")


@dataclass(frozen=True)
class FilterOptions:
    """How a sequence is filtered; every field is checked on construction.

    Attributes
    ----------
    gate : float or None
        Chi-square gate probability on the APR updates (6 dof); None disables it.
    reinit_after : int or None
        Re-initialize from the APR after this many consecutive rejections; None never does.
    iterations : int
        Update iterations (1: EKF, more: iterated EKF).
    apr_scale, rpr_scale : float or (float, float)
        Factors on the networks' variances (see :func:`vkfpos_filter.workflows.calibration.calibrate`); two
        values scale the translation and rotation blocks separately. With ``noise="adaptive"`` they set
        the frames before the causal filter's first take-up, the variances a refit keeps unless the
        frames reject them, and the fallback where the noise cannot be learned.
    estimator : {"ekf", "ukf"}
        "ukf" runs the unscented filter of :mod:`vkfpos_filter.filtering.ukf` (slow; for comparison).
    noise : {"adaptive", "fixed"}
        "adaptive" learns factors on the networks' covariances from the predictions
        (:mod:`vkfpos_filter.noise.scales`); "fixed" takes them as given (the paper's filter).
    em_iterations : int
        At most this many EM steps per fit of the learned noise.
    acceleration : (float, float)
        Without an RPR (an APR alone): the constant-velocity prior's acceleration densities (q_t m^2/s^3,
        q_r rad^2/s^3, see :mod:`vkfpos_filter.filtering.constant_velocity`); with ``noise="adaptive"`` where the
        search for them starts.
    max_speed : float
        The fastest speed (m/s) the camera moves at: a geometric motion that implies more is a missing step
        (default :data:`~vkfpos_filter.data.motion_prior.DEFAULT_MAX_SPEED`, 5 m/s, for a hand-held camera;
        ``inf``: no bound).
    """

    gate: float | None = DEFAULT_GATE
    reinit_after: int | None = DEFAULT_REINIT_AFTER
    iterations: int = 1
    apr_scale: float | tuple = 1.0
    rpr_scale: float | tuple = 1.0
    estimator: str = "ekf"
    noise: str = "adaptive"
    em_iterations: int = DEFAULT_EM_ITERATIONS
    acceleration: tuple = DEFAULT_ACCELERATION
    max_speed: float = DEFAULT_MAX_SPEED

    def __post_init__(self):
        check_policy(self.gate, self.reinit_after, self.iterations)
        variance_scale(self.apr_scale, "apr_scale")
        variance_scale(self.rpr_scale, "rpr_scale")
        if self.estimator not in ESTIMATORS:
            raise InputError(f"unknown estimator {self.estimator!r}; choose one of {', '.join(ESTIMATORS)}")
        if self.noise not in NOISE_MODES:
            raise InputError(f"unknown noise model {self.noise!r}; choose one of {', '.join(NOISE_MODES)}")
        check_count(self.em_iterations, "em_iterations")
        q = tuple(self.acceleration) if isinstance(self.acceleration, tuple | list) else ()
        if len(q) != 2 or not all(isinstance(x, int | float) and 0 < x < float("inf") for x in q):
            raise InputError(f"`acceleration` must be two positive numbers (q_t, q_r), got {self.acceleration!r}")
        if not (isinstance(self.max_speed, int | float) and self.max_speed > 0):  # NaN fails too
            raise InputError(f"`max_speed` must be a positive speed in m/s (inf: no bound), got {self.max_speed!r}")

    @property
    def threshold(self) -> float:
        """The NIS threshold of the gate (inf without one)."""
        return gate_threshold(self.gate)

    def with_changes(self, **changes: Any) -> FilterOptions:
        """A copy with some fields replaced; unknown names are an InputError."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise InputError(f"unknown filter option(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
        return replace(self, **changes) if changes else self
