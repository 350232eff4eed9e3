"""The constant-velocity prior's noise learned from the APR alone, by maximum likelihood.

The densities ``q`` of :mod:`vkfpos_filter.filtering.constant_velocity` and factors on the APR's
covariances are those that maximize the likelihood of the filter's innovations (the prediction-error
decomposition, each NIS cut at the gate so that outliers do not pass for noise), under the log-normal
prior of spread :data:`vkfpos_filter.noise.em.PRIOR_SPREAD` that the RPR's factors have too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..filtering.constant_velocity import DEFAULT_ACCELERATION, cv_forward
from .em import PRIOR_SPREAD

if TYPE_CHECKING:
    from collections.abc import Callable

    from .._typing import FloatArray
    from ..filtering.forward import CVPass

__all__ = ["MotionNoise", "learn_motion_noise"]


class MotionNoise(NamedTuple):
    """The noise of a constant-velocity run: acceleration densities (q_t, q_r) and factors on the APR's
    covariances (translation, rotation); ``learned`` False where they are the given ones."""

    acceleration: tuple
    apr: tuple
    learned: bool


def learn_motion_noise(
    Z: FloatArray, R: FloatArray, valid: np.ndarray, dt: FloatArray, start: tuple = DEFAULT_ACCELERATION,
    apr_start: tuple = (1.0, 1.0), *, threshold: float = np.inf, max_evaluations: int = 200,
    forward: Callable[..., CVPass] | None = None,
) -> MotionNoise:  # fmt: skip
    """The acceleration densities and APR factors that maximize the innovations' likelihood.

    Parameters
    ----------
    Z, R, valid, dt
        As :func:`cv_forward` (R unscaled).
    start, apr_start : (float, float)
        Where the search starts, and the centre of the log-normal prior on the factors.
    threshold : float
        The gate: a rejected measurement counts with its NIS cut at the gate (a trimmed likelihood, so
        that gross outliers do not pass for noise).
    forward : callable, optional
        The forward pass each evaluation runs, :func:`cv_forward` by default (the compiled one is
        ``vkfpos_filter.fusion.backends.choose().cv_forward``).

    Returns
    -------
    MotionNoise
    """
    from scipy.optimize import minimize

    forward = cv_forward if forward is None else forward
    centre = np.log(np.concatenate((start, apr_start)))
    if valid.sum() < 10:
        return MotionNoise(tuple(start), tuple(apr_start), False)

    def cost(log_theta):
        log_theta = np.clip(log_theta, -20.0, 20.0)
        q, a = np.exp(log_theta[:2]), np.exp(log_theta[2:])
        scale = np.repeat(a, 3)
        R_scaled = R * np.sqrt(scale[:, None] * scale[None, :])
        loglik = forward(Z, R_scaled, valid, dt, q, threshold=threshold).loglik.sum()
        prior = 0.5 * np.sum(((log_theta - centre) / PRIOR_SPREAD) ** 2)
        return -loglik + prior

    result = minimize(
        cost, centre, method="Nelder-Mead", options={"maxfev": max_evaluations, "xatol": 0.02, "fatol": 1e-3}
    )
    theta = np.exp(np.clip(result.x, -20.0, 20.0))
    return MotionNoise(tuple(theta[:2]), tuple(theta[2:]), True)
