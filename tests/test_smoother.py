"""The SE(3) RTS smoother against the batch maximum-a-posteriori solution of the same chain."""

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from vkfpos_filter import se3
from vkfpos_filter.fusion import filter_sequence, smooth_sequence
from vkfpos_filter.gaussian import pose_vector_covariance, tangent_covariance
from vkfpos_filter.metrics import translation_errors
from vkfpos_filter.simulation import handheld_trajectory, simulate_predictions


def _whitening(covs):
    """L^-1 with covs = L L^T, so that |L^-1 e|^2 = e^T C^-1 e."""
    return np.linalg.inv(np.linalg.cholesky(covs))


def batch_map(p, start):
    """Minimize sum |Log(Z_k^-1 X_k)|^2_R + |Log(U_k^-1 X_{k-1}^-1 X_k)|^2_Q over all poses."""
    n = len(p)
    Z = se3.from_pose_vector(p.apr_pose)
    W_z = _whitening(tangent_covariance(p.apr_pose, pose_vector_covariance(p.apr_log_var)))
    U_inv = se3.inverse(se3.from_pose_vector(p.rpr_pose))
    W_u = _whitening(tangent_covariance(p.rpr_pose, pose_vector_covariance(p.rpr_log_var)))
    Z_inv = se3.inverse(Z)

    def residuals(x):
        X = start @ se3.exp(x.reshape(n, 6))
        prior = np.einsum("kij,kj->ki", W_z, se3.log(Z_inv @ X))
        between = np.einsum("kij,kj->ki", W_u, se3.log(U_inv @ se3.inverse(X[:-1]) @ X[1:]))
        return np.concatenate((prior.ravel(), between.ravel()))

    sparsity = lil_matrix((6 * n + 6 * (n - 1), 6 * n), dtype=int)
    for k in range(n):
        sparsity[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = 1
    for k in range(n - 1):
        rows = slice(6 * n + 6 * k, 6 * n + 6 * k + 6)
        sparsity[rows, 6 * k : 6 * k + 12] = 1
    solution = least_squares(residuals, np.zeros(6 * n), jac_sparsity=sparsity, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    return start @ se3.exp(solution.x.reshape(n, 6))


def test_smoother_comes_close_to_batch_map():
    t, T = handheld_trajectory(300, seed=21)
    p = simulate_predictions(t, T, seed=22)
    smoothed = smooth_sequence(p, gate=None, noise="fixed")
    optimum = batch_map(p, filter_sequence(p, gate=None, noise="fixed").poses)
    smoother_error = translation_errors(smoothed.poses, T).mean()
    map_error = translation_errors(optimum, T).mean()
    ekf_error = translation_errors(filter_sequence(p, gate=None, noise="fixed").poses, T).mean()
    # measured: the smoother is within 0.1 % of the MAP optimum in mean translation error
    assert abs(smoother_error - map_error) <= 0.02 * map_error
    assert ekf_error > 1.1 * map_error
    # and it is essentially the same trajectory: far closer to the optimum than to the truth
    gap = translation_errors(smoothed.poses, optimum).mean()
    assert gap < 0.1 * map_error
