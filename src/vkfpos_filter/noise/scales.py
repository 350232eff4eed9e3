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
window, at the cost of whole passes: :func:`vkfpos_filter.fusion.sequences.filter_sequence` refits causally at
doubling frame counts, each refit on its new frames with the earlier ones' evidence
(:mod:`vkfpos_filter.fusion.adaptive`).

Where the APR's errors persist beyond what the predictions resolve, :mod:`vkfpos_filter.noise.persistent_errors` says
what the covariances must allow for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..lie.gaussian import scale_blocks, variance_scale
from .em import (
    DEFAULT_EM_ITERATIONS,
    NO_EVIDENCE,
    Evidence,
    NoiseScales,
    estimate_scales,
)  # fmt: skip
from .persistent_errors import CORRELATION_THRESHOLD, MIN_WINDOWS, apr_correlation
from .residuals import log_likelihood, residual_ratios

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = [
    "learn_scales",
    "MIN_LEARNING_FRAMES",
]

#: Fewest frames with an APR a sequence needs before anything is learned (learn_scales).
MIN_LEARNING_FRAMES = 40
#: Half the 99.9 % quantile of chi-square with 2 dof: the log-likelihood gain that learned RPR factors need
#: over the prior ones (learn_scales).
_LR_THRESHOLD = 0.5 * 13.815510557964274
#: Half the 99.9 % quantile of chi-square with 4 dof: the log-likelihood gain that learned factors need over
#: the networks' variances before anything moves (learn_scales).
_MOVE_THRESHOLD = 0.5 * 18.46682695290317


def learn_scales(
    run_smoother: Callable, inputs: tuple, start: np.ndarray, threshold: float, *, prior_ratio: tuple = (1.0, 1.0),
    fallback: tuple = ((1.0, 1.0), (1.0, 1.0)), previous: NoiseScales | None = None,
    iterations: int = DEFAULT_EM_ITERATIONS, ratios: Callable = residual_ratios, likelihood: Callable = log_likelihood,
    carried: Evidence | None = None, keep_evidence: bool = False,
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
    :func:`vkfpos_filter.noise.persistent_errors.persistent_covariance`). Where a sequence has fewer than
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
    carried : Evidence, optional
        ``previous.evidence``, where ``inputs`` are the frames after those it was learned on: EM runs on
        these frames with the earlier ones' statistics (:func:`vkfpos_filter.noise.em.estimate_scales`), and the
        tests count the earlier frames' likelihood too. Where these frames' APR errors look persistent,
        ``previous`` comes back with their ``apr_correlation``, for a refit on every frame.
    keep_evidence : bool
        Return the statistics of the frames learned on (``evidence``), for a later refit on new frames
        (None where a sum is not positive: where re-initializations broke the pass up, the smoother's
        lag-one covariances across them are not the posterior's).

    Returns
    -------
    NoiseScales
    """
    Z, R, valid, U, _ = inputs
    correlation = apr_correlation(Z, R, valid, U, start)
    phi = tuple(map(float, correlation.phi))
    apr_fixed = None
    apr_given, rpr_given = (tuple(map(float, variance_scale(f)[[0, 3]])) for f in fallback)  # per block
    given = (apr_given, rpr_given)
    if valid.sum(axis=1).min() < MIN_LEARNING_FRAMES:  # too few frames: nothing can be told
        return NoiseScales(apr_given, rpr_given, 0, (float("nan"), float("nan")), True)
    if max(phi) > CORRELATION_THRESHOLD:
        if carried is not None:  # a refit on every frame must tell
            return (previous or NoiseScales(apr_given, rpr_given))._replace(apr_correlation=phi, evidence=None)
        if not correlation.resolved:
            return NoiseScales(apr_given, rpr_given, 0, phi, False)
        a = correlation.a if correlation.windows >= MIN_WINDOWS else np.array(apr_given)
        apr_fixed = tuple(map(float, a * (1.0 + correlation.phi) / (1.0 - correlation.phi)))
    scales = estimate_scales(
        run_smoother, inputs, threshold, prior_ratio=prior_ratio, apr_fixed=apr_fixed, start=previous,
        iterations=iterations, ratios=ratios, likelihood=likelihood, carried=carried,
    )  # fmt: skip
    prior = tuple(float(a_b * r_b) for a_b, r_b in zip(scales.apr, prior_ratio, strict=True))

    runs: dict[tuple, tuple] = {}  # the gated passes run so far, by factors

    def run(apr, rpr):
        if (apr, rpr) not in runs:
            runs[apr, rpr] = run_smoother(apr, rpr, True)
        return runs[apr, rpr]

    def likelihood_with(apr, rpr):
        forward = run(apr, rpr)[0]
        earlier = carried.log_likelihood(np.log(np.array(apr + rpr))) if carried is not None else 0.0
        return likelihood(forward, Z, scale_blocks(R, apr), threshold) + earlier

    fitted = likelihood_with(scales.apr, scales.rpr)
    if apr_fixed is None and fitted - likelihood_with(*given) < _MOVE_THRESHOLD:  # the networks' stay
        scales = scales._replace(apr=given[0], rpr=given[1])
    elif fitted - likelihood_with(scales.apr, prior) < _LR_THRESHOLD:
        scales = scales._replace(rpr=prior)
    scales = scales._replace(apr_correlation=phi)
    return _with_evidence(scales, run(scales.apr, scales.rpr), inputs, ratios, carried) if keep_evidence else scales


def _with_evidence(scales, passed, inputs, ratios, carried):
    """The fit with the evidence of its frames (and the ``carried`` of earlier ones) at its factors, from
    the gated pass (forward, Xs, Ps, C) at them."""
    Z, R, valid, U, Q = inputs
    forward, Xs, Ps, C = passed
    apr, rpr = ratios(Z, R, U, Q, Xs, Ps, C)
    steps = np.arange(valid.shape[1] - 1)[None, :] >= np.argmax(valid, axis=1)[:, None]
    before = carried if carried is not None else NO_EVIDENCE
    evidence = before.joined(before.frames + valid.shape[1], apr, valid & forward.accepted, rpr, steps)
    sums = np.concatenate((evidence.apr_sum, evidence.rpr_sum))
    usable = np.isfinite(sums).all() and (sums > 0).all()  # (a pass the gate broke up has none to give)
    return scales._replace(evidence=evidence if usable else None)
