"""Noise scales learned from the predictions themselves: EM on the RTS smoother (offline).

The networks' covariances keep their per-frame shape; what is learned is one factor per block::

    R_k = a_b R_k^net        b in {translation, rotation}, on the APR's tangent blocks
    Q_k = q_b Q_k^net        likewise on the RPR's

(the pose-vector Jacobian is block diagonal, so each block of the tangent covariance scales alone).

EM (Shumway & Stoffer 1982, on the tangent space): the E-step runs the filter and the smoother with the
current factors and forms the expected squared residuals of the smoothed states, the M-step sets each
factor to their mean normalized size. With ``Xs_k Exp(delta_k)``, ``delta_k ~ N(0, Ps_k)`` the smoothed
posterior and ``C_k = cov(delta_{k+1}, delta_k) = Ps_{k+1} A_k^T`` (``A_k`` the smoother's chart-carried
gain, :func:`cross_covariances`), to first order::

    v_k    = Log(Z_k^-1 Xs_k Exp(delta_k)) = e_k + Jr^-1(e_k) delta_k            e_k = Log(Z_k^-1 Xs_k)
    E[v v^T]  = e_k e_k^T + Jv Ps_k Jv^T                                         Jv = Jr^-1(e_k)
    w_k    = Log(U_k^-1 (Xs_k Exp(delta_k))^-1 Xs_{k+1} Exp(delta_{k+1}))
           = m_k + Jr^-1(m_k) (delta_{k+1} - Ad(M_k^-1) delta_k)                M_k = Xs_k^-1 Xs_{k+1},
                                                                                  m_k = Log(U_k^-1 M_k)
    E[w w^T]  = m_k m_k^T + Jw (Ps_{k+1} + D Ps_k D^T - C_k D^T - D C_k^T) Jw^T    Jw = Jr^-1(m_k), D = Ad(M_k^-1)
    a_b = mean_k tr((R_k,bb^net)^-1 E[v v^T]_bb) / 3                              (M-step; frames the gate kept)
    q_b = mean_k tr((Q_k,bb^net)^-1 E[w w^T]_bb) / 3

The first E-step runs ungated with the networks' factors and its M-step takes medians (robust to gross
APR errors while the factors are still far off); the later ones gate with the current factors.

Why the smoother and not a per-step variational update (Sarkka & Nummenmaa's for R, Huang et al.'s for
R and P^-): those match the innovations' covariance at lag 0, ``E[r r^T] = H P^- H^T + R``, and their
fixed points satisfy only that sum. Where the APR is much noisier than one RPR step (the usual case),
the ratio of the two, which sets the filter's gain and most of its error, shows only in how the
innovations correlate over the filter's averaging window, and the one-step posterior of the RPR noise
barely moves from its prior (its update is of order ``(qQ / S)^2``). EM on the smoother sees that
window, at the cost of whole passes: :func:`vkfpos_filter.fusion.filter_sequence` refits causally on
the frames before, at doubling frame counts.

Where the APR's errors persist beyond what the predictions resolve, :mod:`vkfpos_filter.persistence` says
what the covariances must allow for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from . import _se3
from .errors import InputError
from .gaussian import CHI2_3_MEDIAN_OVER_MEAN, block_ratios, variance_scale
from .persistence import CORRELATION_THRESHOLD, MIN_WINDOWS, apr_correlation
from .smoother import gains

if TYPE_CHECKING:
    from collections.abc import Callable

    from ._typing import ArrayLike, FloatArray
    from .forward import ForwardPass

__all__ = [
    "NoiseScales",
    "estimate_scales",
    "learn_scales",
    "cross_covariances",
    "residual_ratios",
    "log_likelihood",
    "scale_blocks",
    "DEFAULT_EM_ITERATIONS",
    "EM_TOL",
    "PRIOR_SPREAD",
    "MIN_LEARNING_FRAMES",
    "map_log_factors",
]

#: Fewest frames with an APR a sequence needs before anything is learned (learn_scales).
MIN_LEARNING_FRAMES = 40
#: At most this many EM iterations.
DEFAULT_EM_ITERATIONS = 80
#: EM stops when no factor changes by more than this fraction.
EM_TOL = 1e-3
#: Spread (standard deviation) of the normal prior on the log factors: a factor of 10 is one sigma.
PRIOR_SPREAD = float(np.log(10.0))
_NEWTON_STEPS = 8
#: Learned factors stay within [1e-6, 1e6] of the networks' variances.
_LOG_BOUND = float(np.log(1e6))
#: Half the 99.9 % quantile of chi-square with 2 dof: the log-likelihood gain that learned RPR factors need
#: over the prior ones (learn_scales).
_LR_THRESHOLD = 0.5 * 13.815510557964274
#: Half the 99.9 % quantile of chi-square with 4 dof: the log-likelihood gain that learned factors need over
#: the networks' variances before anything moves (learn_scales).
_MOVE_THRESHOLD = 0.5 * 18.46682695290317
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


def _transpose(A):
    return np.swapaxes(A, -1, -2)


def cross_covariances(
    X: FloatArray,
    Xs: FloatArray,
    Ps: FloatArray,
    X_prior: FloatArray,
    P: FloatArray,
    P_prior: FloatArray,
    F: FloatArray,
) -> FloatArray:
    """The smoother's lag-one covariances ``C_k = cov(delta_{k+1}, delta_k) = Ps_{k+1} A_k^T``.

    ``A_k = Jr(d_k) G_k Jr^-1(Delta_k)`` carries the gain between the charts of the smoothed poses
    (:mod:`vkfpos_filter.smoother`): ``d_k = Log(X_k^-1 Xs_k)``, ``Delta_k = Log((X^-_{k+1})^-1 Xs_{k+1})``.
    Shapes as :func:`vkfpos_filter.smoother.rts_smooth` (..., N, ...); returns (..., N - 1, 6, 6).
    """

    G = gains(P, P_prior, F)
    d = _se3.log(_se3.inverse(X[..., :-1, :, :]) @ Xs[..., :-1, :, :])
    Delta = _se3.log(_se3.inverse(X_prior[..., 1:, :, :]) @ Xs[..., 1:, :, :])
    A = _se3.jr(d) @ G @ _se3.jr_inv(Delta)
    return Ps[..., 1:, :, :] @ _transpose(A)


def residual_ratios(
    Z: FloatArray, R: FloatArray, U: FloatArray, Q: FloatArray, Xs: FloatArray, Ps: FloatArray, C: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Normalized expected squared residuals of the smoothed states (module equations).

    Parameters
    ----------
    Z, R : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        APR poses and the networks' tangent covariances (unscaled).
    U, Q : ndarray of shape (B, N - 1, 4, 4), (B, N - 1, 6, 6)
        RPR motions and covariances (unscaled).
    Xs, Ps : ndarray of shape (B, N, 4, 4), (B, N, 6, 6)
        Smoothed states.
    C : ndarray of shape (B, N - 1, 6, 6)
        :func:`cross_covariances`.

    Returns
    -------
    apr : ndarray of shape (B, N, 2)
        ``tr(R_bb^-1 E[v v^T]_bb) / 3`` per frame and block (1 on average when R is right).
    rpr : ndarray of shape (B, N - 1, 2)
        The same for the RPR.
    """
    e = _se3.log(_se3.inverse(Z) @ Xs)
    Jv = _se3.jr_inv(e)
    Ev = e[..., :, None] * e[..., None, :] + Jv @ Ps @ _transpose(Jv)
    M = _se3.inverse(Xs[..., :-1, :, :]) @ Xs[..., 1:, :, :]
    m = _se3.log(_se3.inverse(U) @ M)
    Jw = _se3.jr_inv(m)
    D = _se3.adjoint(_se3.inverse(M))
    CDt = C @ _transpose(D)
    eta = Ps[..., 1:, :, :] + D @ Ps[..., :-1, :, :] @ _transpose(D) - CDt - _transpose(CDt)
    Ew = m[..., :, None] * m[..., None, :] + Jw @ eta @ _transpose(Jw)
    return block_ratios(Ev, R), block_ratios(Ew, Q)


def log_likelihood(forward: ForwardPass, Z: FloatArray, R: FloatArray, threshold: float) -> float:
    """The forward pass's log-likelihood of the APR measurements, up to a constant, with the gate's
    rejections counted at the gate (a Huber-like bound, so that passes that reject different frames
    compare): ``-1/2 sum_k (min(NIS_k, threshold) + log det S_k)``, ``S_k = H P^- H^T + R``, ``H = Jl^-1(r)``.

    Z, R are the APR's poses and the tangent covariances the pass used, (B, N, ...); frames without a
    tried update (NaN NIS) do not count.
    """
    tried = np.isfinite(forward.nis)
    X_prior, P_prior = np.asarray(forward.X_prior), np.asarray(forward.P_prior)  # a pass that kept them
    r = _se3.log(_se3.inverse(X_prior[tried]) @ Z[tried])
    H = _se3.jl_inv(r)
    S = H @ P_prior[tried] @ _transpose(H) + R[tried]
    _, log_det = np.linalg.slogdet(S)
    return float(-0.5 * np.sum(np.minimum(forward.nis[tried], threshold) + log_det))


def _robust_mean(ratios, mask):
    """Per-block median of the ratios over the masked entries, over the chi-square(3) median/mean: (2,);
    NaN where nothing is masked in."""
    if not mask.any():
        return np.full(2, np.nan)
    return np.array([np.median(ratios[..., b][mask]) / CHI2_3_MEDIAN_OVER_MEAN for b in range(2)])


def map_log_factors(ratios: np.ndarray, mask: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """The M-step with the log-normal prior: log factors (2,) maximizing, per block, in u = log factor,
    ``-(m/2) (u + rbar e^-u) - (u - mu)^2 / (2 SPREAD^2)`` (m = 3 residuals a frame, rbar their mean
    ratio); concave, solved by Newton's method from ``log rbar``."""
    out = np.empty(2)
    for b in range(2):
        x = ratios[..., b][mask]
        m, rbar = 3.0 * x.size, max(float(np.mean(x)), 1e-300) if x.size else 1.0
        u = np.log(rbar) if x.size else mu[b]
        for _ in range(_NEWTON_STEPS):
            slope = -0.5 * m * (1.0 - rbar * np.exp(-u)) - (u - mu[b]) / PRIOR_SPREAD**2
            curvature = -0.5 * m * rbar * np.exp(-u) - 1.0 / PRIOR_SPREAD**2
            u -= slope / curvature
        out[b] = u
    return out


def _log_prior(log_theta, mu):
    return float(-0.5 * np.sum((log_theta - mu) ** 2) / PRIOR_SPREAD**2)


def scale_blocks(C: FloatArray, scale: ArrayLike) -> FloatArray:
    """Covariances (..., 6, 6) with their translation and rotation blocks times ``scale`` (t, r), or all
    times one number; the pose-vector covariances are block diagonal, so this is how variance factors act
    on them."""
    scale = np.asarray(scale, dtype=np.float64)
    if scale.ndim == 0:
        return C * scale
    root = np.sqrt(np.repeat(scale, 3))
    return C * root[:, None] * root[None, :]


def estimate_scales(
    run_smoother: Callable, inputs: tuple, threshold: float, *, prior_ratio: tuple = (1.0, 1.0),
    apr_fixed: tuple | None = None, start: NoiseScales | None = None, iterations: int = DEFAULT_EM_ITERATIONS,
    tol: float = EM_TOL, ratios: Callable = residual_ratios, likelihood: Callable = log_likelihood,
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
        (translation, rotation) of the APR and the RPR (see :func:`vkfpos_filter.fusion.learn_noise`).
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

    Returns
    -------
    NoiseScales
    """
    if int(iterations) < 1:
        raise InputError(f"`iterations` must be >= 1, got {iterations}")
    Z, R, valid, U, Q = inputs
    N = valid.shape[1]
    steps = np.arange(N - 1)[None, :] >= np.argmax(valid, axis=1)[:, None]  # RPR steps inside the pass
    calls, mu = 0, None

    def em_step(log_theta, gated=True):
        """(next log factors, log posterior at log_theta)."""
        nonlocal calls
        calls += 1
        theta = np.exp(log_theta)
        forward, Xs, Ps, C = run_smoother(tuple(theta[:2]), tuple(theta[2:]), gated)
        apr, rpr = ratios(Z, R, U, Q, Xs, Ps, C)
        kept = valid & forward.accepted
        if not gated:
            robust = np.concatenate((_robust_mean(apr, kept), _robust_mean(rpr, steps) if N > 1 else theta[2:]))
            robust = np.where(np.isfinite(robust), robust, theta)
            return np.clip(robust, np.exp(-_LOG_BOUND), np.exp(_LOG_BOUND)), None
        new_apr = map_log_factors(apr, kept, mu[:2]) if apr_fixed is None else log_theta[:2]
        new_rpr = map_log_factors(rpr, steps, mu[2:]) if N > 1 else log_theta[2:]
        posterior = likelihood(forward, Z, scale_blocks(R, theta[:2]), threshold) + _log_prior(log_theta, mu)
        fitted = np.clip(np.concatenate((new_apr, new_rpr)), -_LOG_BOUND, _LOG_BOUND)
        if not (np.isfinite(fitted).all() and np.isfinite(posterior)):  # a pass that broke down: stay
            return log_theta, -np.inf
        return fitted, posterior

    def squarem(log_theta, budget):
        """Run from log_theta for about ``budget`` EM steps: (log factors, log posterior, converged)."""
        used, posterior = 0, -np.inf
        while used < budget:
            theta_1, posterior = em_step(log_theta)
            used += 1
            if np.max(np.abs(np.expm1(theta_1 - log_theta))) < tol:
                return theta_1, posterior, True
            theta_2, _ = em_step(theta_1)
            r, v = theta_1 - log_theta, theta_2 - 2.0 * theta_1 + log_theta
            alpha = -np.linalg.norm(r) / max(np.linalg.norm(v), 1e-300)
            alpha = min(-1.0, max(alpha, -_MAX_EXTRAPOLATION))
            log_theta, _ = em_step(log_theta - 2.0 * alpha * r + alpha**2 * v)
            used += 2
        return log_theta, posterior, False

    fixed = np.zeros(2) if apr_fixed is None else np.log(np.asarray(apr_fixed, dtype=np.float64))
    first, _ = em_step(np.concatenate((fixed, fixed)), gated=False)
    first = np.log(first)
    if apr_fixed is not None:
        first[:2] = fixed
    mu = np.concatenate((first[:2], first[:2] + np.log(np.asarray(prior_ratio, dtype=np.float64))))
    if start is None:
        starts = [first] + [np.concatenate((first[:2], first[:2] + np.log(ratio))) for ratio in _START_RATIOS]
    else:
        starts = [first, np.log(np.array(tuple(start.apr) + tuple(start.rpr)))]
        if apr_fixed is not None:
            starts[1][:2] = fixed
    runs = [squarem(start, _START_STEPS) for start in starts]
    log_theta, _, converged = max(runs, key=lambda run: run[1])
    if not converged:
        log_theta, _, _ = squarem(log_theta, max(0, int(iterations) - calls))
    scales = np.exp(log_theta)
    return NoiseScales(tuple(map(float, scales[:2])), tuple(map(float, scales[2:])), calls)


def learn_scales(
    run_smoother: Callable, inputs: tuple, start: np.ndarray, threshold: float, *, prior_ratio: tuple = (1.0, 1.0),
    fallback: tuple = ((1.0, 1.0), (1.0, 1.0)), previous: NoiseScales | None = None,
    iterations: int = DEFAULT_EM_ITERATIONS, ratios: Callable = residual_ratios, likelihood: Callable = log_likelihood,
) -> NoiseScales:  # fmt: skip
    """The factors of the networks' covariances, learned from the predictions alone.

    White APR errors: MAP-EM over all four factors (:func:`estimate_scales`). The learned factors replace
    the networks' variances (``fallback``: the options' factors, 1 by default) only where the frames
    reject those: where they raise the log-likelihood by more than half the 99.9 % quantile of chi-square
    with 4 dof (Wilks: twice the log-likelihood ratio of nested models is asymptotically chi-square with
    as many dof as free parameters). The level is strict because the gated likelihood of a filter with
    heteroscedastic inputs and gross APR errors is not the model's: on honest inputs its ratio ran at
    about 2.5 times chi-square's mean, and at the 95 % level refits on 80-320 frames moved an RPR factor
    to x0.12 or x6 (10 % behind the fixed filter on the frames after). A factor off by x10 raises it by
    hundreds within 40 frames. Each refit tests afresh against the networks' variances, so a stretch too
    short to tell moves nothing and a chance move is undone by the next refit.

    APR errors that persist from frame to frame (:func:`apr_correlation` above ``CORRELATION_THRESHOLD``
    in a block) carry less information than their number says, and a white-noise EM would explain their
    slow part as RPR drift (the filter then follows the APR's error); where the variogram resolves them,
    the APR factors are set to the effective-sample-size inflation ``a (1 + phi) / (1 - phi)`` (the
    variance of the mean of an AR(1) sequence, per sample, over that of white noise) of the fitted factors
    ``a`` (of the fallback ones while the frames span fewer than ``MIN_WINDOWS`` correlation lengths), and
    EM learns the RPR factors.

    Either way, the learned RPR factors replace the prior ones (``prior_ratio`` times the APR factors: the
    networks' own RPR-to-APR ratio by default) only where they raise the log-likelihood by more than half
    the 99.9 % quantile of chi-square with 2 dof: on calibrated inputs the ratio stays as the networks give
    it, where EM alone would move it by its noise. Where the variogram does not resolve the persistence
    (errors that persist over more frames than the RPR chain holds, as with networks whose errors follow
    the scene rather than the image noise), nothing can be learned without ground truth: ``fallback`` is
    returned, marked ``identified=False`` (the filter and the smoother then report
    :func:`vkfpos_filter.persistence.persistent_covariance`). Where a sequence has fewer than
    ``MIN_LEARNING_FRAMES`` frames with an APR, too few for the variogram to tell persistent errors from
    white ones (its lags up to 8 need ``MIN_PAIRS`` frame pairs each), nothing is learned either:
    ``fallback`` is returned as it is, the networks' variances taken as given (the fixed filter), with
    ``apr_correlation`` NaN. On 20-30 frames of the demo networks EM alone learned factors of 1/2000 and
    NEES of 15000-25000: a few frames cannot identify a factor.

    Parameters
    ----------
    run_smoother, inputs, threshold, prior_ratio, iterations, ratios, likelihood
        As :func:`estimate_scales`.
    start : ndarray of int, shape (B,)
        Each sequence's first frame with an APR.
    fallback : ((float, float), (float, float))
        The APR and RPR factors kept where the errors' persistence is not resolved.
    previous : NoiseScales, optional
        Factors learned before on part of these data, EM's second start (:func:`estimate_scales`).

    Returns
    -------
    NoiseScales
    """
    Z, R, valid, U, _ = inputs
    correlation = apr_correlation(Z, R, valid, U, start)
    phi = tuple(map(float, correlation.phi))
    apr_fixed = None
    apr_fallback, rpr_fallback = (variance_scale(f)[[0, 3]] for f in fallback)
    if valid.sum(axis=1).min() < MIN_LEARNING_FRAMES:  # too few frames: nothing can be told
        nothing = (float("nan"), float("nan"))
        return NoiseScales(tuple(map(float, apr_fallback)), tuple(map(float, rpr_fallback)), 0, nothing, True)
    if max(phi) > CORRELATION_THRESHOLD:
        if not correlation.resolved:
            return NoiseScales(tuple(map(float, apr_fallback)), tuple(map(float, rpr_fallback)), 0, phi, False)
        a = correlation.a if correlation.windows >= MIN_WINDOWS else apr_fallback
        apr_fixed = tuple(map(float, a * (1.0 + correlation.phi) / (1.0 - correlation.phi)))
    scales = estimate_scales(
        run_smoother, inputs, threshold, prior_ratio=prior_ratio, apr_fixed=apr_fixed, start=previous,
        iterations=iterations, ratios=ratios, likelihood=likelihood,
    )  # fmt: skip
    prior = tuple(float(a_b * r_b) for a_b, r_b in zip(scales.apr, prior_ratio, strict=True))

    def likelihood_with(apr, rpr):
        forward = run_smoother(apr, rpr, True)[0]
        return likelihood(forward, Z, scale_blocks(R, apr), threshold)

    fitted = likelihood_with(scales.apr, scales.rpr)
    if apr_fixed is None:  # white errors: the networks' variances stay unless the frames reject them
        given = tuple(map(float, apr_fallback)), tuple(map(float, rpr_fallback))
        if fitted - likelihood_with(*given) < _MOVE_THRESHOLD:
            return scales._replace(apr=given[0], rpr=given[1], apr_correlation=phi)
    if fitted - likelihood_with(scales.apr, prior) < _LR_THRESHOLD:
        scales = scales._replace(rpr=prior)
    return scales._replace(apr_correlation=phi)
