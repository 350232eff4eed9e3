"""Learning the noise: factors on the networks' covariances, and the motion prior's densities.

- :mod:`.residuals`: the smoother's residuals and lag-one covariances (EM's E-step), the log-likelihood;
- :mod:`.em`: EM's M-step and iterations on those statistics;
- :mod:`.persistent_errors`: APR errors that persist over frames (variogram, consider covariance);
- :mod:`.scales`: the scales learned on a sequence (``learn_scales``) and the tests that keep the
  variances honest;
- :mod:`.motion`: the constant-velocity prior's densities learned by maximum likelihood.

May import: :mod:`vkfpos_filter.filtering`, :mod:`vkfpos_filter.lie` and the root's helpers.
"""
