"""Chi-square quantiles and probabilities from ``scipy.special`` (``scipy.stats`` costs a second to import)."""

import numpy as np
from scipy.special import erf, gammainc, gammaincinv

__all__ = ["ppf", "cdf", "inside_k_sigma", "mean_band"]


def ppf(probability, dof):
    """Quantile of chi-square with ``dof`` degrees of freedom: ``2 P^-1(dof / 2, p)``."""
    return 2.0 * gammaincinv(0.5 * np.asarray(dof, dtype=np.float64), probability)


def cdf(x, dof):
    """P(chi-square(dof) <= x) = P(dof / 2, x / 2) (regularized lower incomplete gamma)."""
    return gammainc(0.5 * np.asarray(dof, dtype=np.float64), 0.5 * np.asarray(x, dtype=np.float64))


def inside_k_sigma(k):
    """P(|N(0, 1)| <= k) = erf(k / sqrt 2): the probability of the k-sigma region in any dimension."""
    return float(erf(k / np.sqrt(2.0)))


def mean_band(n, dof, probability=0.95):
    """The central ``probability`` band (lo, hi) of the mean of n independent chi-square(dof) values."""
    tail = 0.5 * (1.0 - probability)
    return float(ppf(tail, dof * n) / n), float(ppf(1.0 - tail, dof * n) / n)
