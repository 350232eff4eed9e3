"""MAP-EM for the block factors on the networks' covariances, from several starts, accelerated by SQUAREM
(the model and the E-step: :mod:`vkfpos_filter.noise.scales`, :mod:`vkfpos_filter.noise.residuals`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..errors import InputError
from ..lie.gaussian import CHI2_3_MEDIAN_OVER_MEAN, scale_blocks
from .residuals import log_likelihood, residual_ratios

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ["NoiseScales", "Evidence", "NO_EVIDENCE", "estimate_scales", "map_log_factors", "DEFAULT_EM_ITERATIONS",
           "EM_TOL", "PRIOR_SPREAD"]  # fmt: skip

#: At most this many EM iterations.
DEFAULT_EM_ITERATIONS = 80
#: EM stops when no factor changes by more than this fraction.
EM_TOL = 1e-3
#: Spread (standard deviation) of the normal prior on the log factors: a factor of 10 is one sigma.
PRIOR_SPREAD = float(np.log(10.0))
_NEWTON_STEPS = 8
#: Learned factors stay within [1e-6, 1e6] of the networks' variances.
_LOG_BOUND = float(np.log(1e6))
#: RPR factors of the extra EM starts, relative to the APR's.
_START_RATIOS = (1.0, 1e-2, 1e-4)
#: EM steps each start runs before the best one is kept.
_START_STEPS = 9
#: Largest SQUAREM step length |alpha| (in EM steps).
_MAX_EXTRAPOLATION = 20.0


class NoiseScales(NamedTuple):
    """Variance factors (translation, rotation) on the networks' covariances.

    Attributes
    ----------
    apr, rpr : tuple of float
        ``(a_t, a_r)`` and ``(q_t, q_r)``: the filter's R and Q are these times the networks' blocks.
    iterations : int
        EM steps run.
    apr_correlation : tuple of float
        The AR(1) coefficients (translation, rotation) found in the APR's errors (0: white).
    identified : bool
        False where the errors persist beyond what the predictions resolve and the factors are the
        fallback ones (:func:`learn_scales`). Where the frames were too few to learn anything,
        ``apr_correlation`` is NaN and the factors are the fallback ones, taken as given.
    """

    apr: tuple
    rpr: tuple
    iterations: int = 0
    apr_correlation: tuple = (0.0, 0.0)
    identified: bool = True
    evidence: Evidence | None = None


class Evidence(NamedTuple):
    """What the frames a fit learned on say about the factors: the sums of their normalized expected squared
    residuals (:func:`vkfpos_filter.noise.residuals.residual_ratios`, at the factors found) and how many there
    are, per block, for the APR (frames the gate kept) and the RPR (steps). Under factors ``a`` their
    log-likelihood is ``-(3 n / 2) (log a + (sum / n) / a)`` per block: the sufficient statistics that let a
    later refit learn on its new frames only (:func:`estimate_scales`).

    Attributes
    ----------
    frames : int
        The frames 0 .. frames - 1 they come from.
    apr_sum, rpr_sum : ndarray of shape (2,)
    apr_count, rpr_count : int
    """

    frames: int
    apr_sum: np.ndarray
    apr_count: int
    rpr_sum: np.ndarray
    rpr_count: int

    def log_likelihood(self, log_theta: np.ndarray) -> float:
        """The frames' log-likelihood (up to a constant) at the log factors (a_t, a_r, q_t, q_r)."""
        sums, counts = np.concatenate((self.apr_sum, self.rpr_sum)), np.repeat([self.apr_count, self.rpr_count], 2)
        return float(-1.5 * np.sum(counts * log_theta + sums * np.exp(-log_theta)))

    def joined(self, frames: int, apr: np.ndarray, kept: np.ndarray, rpr: np.ndarray, steps: np.ndarray) -> Evidence:
        """This evidence and that of the ratios (B, n, 2) of later frames up to ``frames`` (apr over the masked
        ``kept``, rpr over ``steps``)."""
        return Evidence(frames, self.apr_sum + apr[kept].sum(axis=0), self.apr_count + int(kept.sum()),
                        self.rpr_sum + rpr[steps].sum(axis=0), self.rpr_count + int(steps.sum()))  # fmt: skip


#: The evidence of no frames.
NO_EVIDENCE = Evidence(0, np.zeros(2), 0, np.zeros(2), 0)


def _robust_mean(ratios, mask):
    """Per-block median of the ratios over the masked entries, over the chi-square(3) median/mean: (2,);
    NaN where nothing is masked in."""
    if not mask.any():
        return np.full(2, np.nan)
    return np.array([np.median(ratios[..., b][mask]) / CHI2_3_MEDIAN_OVER_MEAN for b in range(2)])


def map_log_factors(
    ratios: np.ndarray, mask: np.ndarray, mu: np.ndarray, carried: tuple = (np.zeros(2), 0)
) -> np.ndarray:
    """The M-step with the log-normal prior: log factors (2,) maximizing, per block, in u = log factor,
    ``-(m/2) (u + rbar e^-u) - (u - mu)^2 / (2 SPREAD^2)`` (m = 3 residuals a frame, rbar their mean
    ratio, over the masked ratios and the ``carried`` (sums (2,), count) of earlier frames); concave,
    solved by Newton's method from ``log rbar``."""
    out = np.empty(2)
    sums, count = carried
    for b in range(2):
        x = ratios[..., b][mask]
        n = x.size + count
        m, rbar = 3.0 * n, max(float((np.sum(x) + sums[b]) / n), 1e-300) if n else 1.0
        u = np.log(rbar) if n else mu[b]
        for _ in range(_NEWTON_STEPS):
            slope = -0.5 * m * (1.0 - rbar * np.exp(-u)) - (u - mu[b]) / PRIOR_SPREAD**2
            curvature = -0.5 * m * rbar * np.exp(-u) - 1.0 / PRIOR_SPREAD**2
            u -= slope / curvature
        out[b] = u
    return out


def _log_prior(log_theta, mu):
    return float(-0.5 * np.sum((log_theta - mu) ** 2) / PRIOR_SPREAD**2)


def estimate_scales(
    run_smoother: Callable, inputs: tuple, threshold: float, *, prior_ratio: tuple = (1.0, 1.0),
    apr_fixed: tuple | None = None, start: NoiseScales | None = None, iterations: int = DEFAULT_EM_ITERATIONS,
    tol: float = EM_TOL, ratios: Callable = residual_ratios, likelihood: Callable = log_likelihood,
    carried: Evidence | None = None,
) -> NoiseScales:  # fmt: skip
    """MAP-EM for the four block factors (module notes), from several starts, accelerated by SQUAREM.

    The first, robust step (ungated, medians) gives the APR factors ``a0``; the log factors then get a
    normal prior of spread ``PRIOR_SPREAD`` centred at ``log a0`` for the APR and ``log(a0 prior_ratio)``
    for the RPR (the networks' own ratio of RPR to APR variances when ``prior_ratio`` is 1). Without it
    short stretches give degenerate maxima of the likelihood: a factor at 0, one network believed
    exactly, its covariance collapsing. On long ones the data outweigh it.

    EM also moves the RPR factors slowly where the APR is much noisier than one RPR step (the
    likelihood is flat along them) and can settle on the wrong side of that flat ridge; so it starts from
    the robust step with the RPR factors as it found them and at 1, 1e-2 and 1e-4 times the APR factors,
    runs each a few steps, keeps the start of highest posterior (:func:`log_likelihood` plus the prior)
    and runs that one on. Steps are extrapolated in log space (Varadhan & Roland 2008, SQUAREM scheme S3:
    ``theta' = theta_0 - 2 alpha r + alpha^2 v`` with ``r = M(theta_0) - theta_0``,
    ``v = M(M(theta_0)) - 2 M(theta_0) + theta_0``, ``alpha = -|r| / |v|``), each extrapolation followed by
    one plain EM step.

    Parameters
    ----------
    run_smoother : callable
        ``run_smoother(apr_scale, rpr_scale, gated)`` -> (forward pass with priors, Xs, Ps, C) for factors
        (translation, rotation) of the APR and the RPR (see :func:`vkfpos_filter.fusion.sequences.learn_noise`).
    inputs : tuple
        ``(Z, R, valid, U, Q)``: the networks' tangent inputs, batch-major, unscaled.
    threshold : float
        The gate's NIS threshold (for the likelihood; inf without a gate).
    prior_ratio : (float, float)
        Prior RPR over APR factors (translation, rotation).
    apr_fixed : (float, float), optional
        Keep the APR factors at these and learn the RPR's only (see :func:`learn_scales`).
    start : NoiseScales, optional
        Factors found before on part of these data (a causal refit): the second start, in place of the
        fixed ratios.
    iterations : int
        At most this many EM steps (E-step and M-step) in all.
    tol : float
        Stop when every factor changes by less than this fraction in one EM step.
    ratios, likelihood : callable
        :func:`residual_ratios` and :func:`log_likelihood`, or their compiled mirrors
        (:mod:`vkfpos_filter._kernels.noise`).
    carried : Evidence, optional
        What earlier frames said (``inputs`` are the frames after them, and ``start`` their fit): EM then
        runs from ``start`` alone, with the prior centred there, and its M-step and posterior count the
        carried sums beside the new frames' (incremental EM, Neal & Hinton 1998: the earlier frames'
        expected statistics kept from their last E-step).

    Returns
    -------
    NoiseScales
    """
    if int(iterations) < 1:
        raise InputError(f"`iterations` must be >= 1, got {iterations}")
    run = _EMRun(run_smoother, inputs, threshold, apr_fixed, tol, ratios, likelihood, carried)
    if carried is not None and start is not None and apr_fixed is None:
        run.mu = np.log(np.array(tuple(start.apr) + tuple(start.rpr)))
        log_theta, _, _ = run.squarem(run.mu.copy(), int(iterations))
        return _scales(log_theta, run.calls)
    fixed = np.zeros(2) if apr_fixed is None else np.log(np.asarray(apr_fixed, dtype=np.float64))
    first, _ = run.step(np.concatenate((fixed, fixed)), gated=False)
    first = np.log(first)
    if apr_fixed is not None:
        first[:2] = fixed
    run.mu = np.concatenate((first[:2], first[:2] + np.log(np.asarray(prior_ratio, dtype=np.float64))))
    if start is None:
        starts = [first] + [np.concatenate((first[:2], first[:2] + np.log(ratio))) for ratio in _START_RATIOS]
    else:
        starts = [first, np.log(np.array(tuple(start.apr) + tuple(start.rpr)))]
        if apr_fixed is not None:
            starts[1][:2] = fixed
    runs = [run.squarem(start, _START_STEPS) for start in starts]
    log_theta, _, converged = max(runs, key=lambda result: result[1])
    if not converged:
        log_theta, _, _ = run.squarem(log_theta, max(0, int(iterations) - run.calls))
    return _scales(log_theta, run.calls)


def _scales(log_theta, calls):
    """NoiseScales from the log factors (APR translation, rotation, RPR translation, rotation)."""
    scales = np.exp(log_theta)
    return NoiseScales(tuple(map(float, scales[:2])), tuple(map(float, scales[2:])), calls)


class _EMRun:
    """One run of :func:`estimate_scales`: its inputs, the prior's centre ``mu`` (set once the robust step
    has run) and the count of E-steps."""

    def __init__(self, run_smoother, inputs, threshold, apr_fixed, tol, ratios, likelihood, carried):
        self.run_smoother, self.inputs, self.threshold, self.apr_fixed = run_smoother, inputs, threshold, apr_fixed
        self.tol, self.ratios, self.likelihood, self.carried = tol, ratios, likelihood, carried
        valid = inputs[2]
        self.N = valid.shape[1]
        self.steps = np.arange(self.N - 1)[None, :] >= np.argmax(valid, axis=1)[:, None]  # RPR steps in the pass
        none = (np.zeros(2), 0)
        c = carried
        self.before = ((c.apr_sum, c.apr_count), (c.rpr_sum, c.rpr_count)) if c else (none, none)
        self.calls, self.mu = 0, None

    def step(self, log_theta, gated=True):
        """One EM step: (next log factors, log posterior at log_theta)."""
        Z, R, valid, U, Q = self.inputs
        self.calls += 1
        theta = np.exp(log_theta)
        forward, Xs, Ps, C = self.run_smoother(tuple(theta[:2]), tuple(theta[2:]), gated)
        apr, rpr = self.ratios(Z, R, U, Q, Xs, Ps, C)
        kept = valid & forward.accepted
        if not gated:
            robust_rpr = _robust_mean(rpr, self.steps) if self.N > 1 else theta[2:]
            robust = np.concatenate((_robust_mean(apr, kept), robust_rpr))
            robust = np.where(np.isfinite(robust), robust, theta)
            return np.clip(robust, np.exp(-_LOG_BOUND), np.exp(_LOG_BOUND)), None
        mu, before = self.mu, self.before
        new_apr = map_log_factors(apr, kept, mu[:2], before[0]) if self.apr_fixed is None else log_theta[:2]
        new_rpr = map_log_factors(rpr, self.steps, mu[2:], before[1]) if self.N > 1 else log_theta[2:]
        posterior = self.likelihood(forward, Z, scale_blocks(R, theta[:2]), self.threshold) + _log_prior(log_theta, mu)
        posterior += self.carried.log_likelihood(log_theta) if self.carried is not None else 0.0
        fitted = np.clip(np.concatenate((new_apr, new_rpr)), -_LOG_BOUND, _LOG_BOUND)
        if not (np.isfinite(fitted).all() and np.isfinite(posterior)):  # a pass that broke down: stay
            return log_theta, -np.inf
        return fitted, posterior

    def squarem(self, log_theta, budget):
        """Run from log_theta for about ``budget`` EM steps: (log factors, log posterior, converged)."""
        used, posterior = 0, -np.inf
        while used < budget:
            theta_1, posterior = self.step(log_theta)
            used += 1
            if np.max(np.abs(np.expm1(theta_1 - log_theta))) < self.tol:
                return theta_1, posterior, True
            theta_2, _ = self.step(theta_1)
            r, v = theta_1 - log_theta, theta_2 - 2.0 * theta_1 + log_theta
            alpha = -np.linalg.norm(r) / max(np.linalg.norm(v), 1e-300)
            alpha = min(-1.0, max(alpha, -_MAX_EXTRAPOLATION))
            log_theta, _ = self.step(log_theta - 2.0 * alpha * r + alpha**2 * v)
            used += 2
        return log_theta, posterior, False
