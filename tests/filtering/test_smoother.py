"""The SE(3) RTS smoother against the batch maximum-a-posteriori solution of the same chain."""

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from vkfpos_filter.data.predictions import Predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.metrics import translation_errors
from vkfpos_filter.filtering.forward import restarted
from vkfpos_filter.fusion.sequences import filter_sequence, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.lie.gaussian import pose_vector_covariance, tangent_covariance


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


def _restarting(seed):
    """Predictions whose APR jumps 1 m aside from frame 80 on: the gate rejects it ten times in a row and the
    filter restarts from it at frame 89; and that frame."""
    t, T = handheld_trajectory(160, seed=seed)
    p = simulate_predictions(t, T, seed=seed + 1)
    p.apr_pose[80:, 0] += 1.0
    restart = 89
    return p, restart


def _cut(p, lo, hi):
    return Predictions(p.timestamps[lo:hi], p.apr_pose[lo:hi], p.apr_log_var[lo:hi], p.rpr_pose[lo : hi - 1],
                       p.rpr_log_var[lo : hi - 1])  # fmt: skip


def test_a_restart_breaks_the_smoothers_chain():
    """Where the filter restarts from the APR (it judged its own state wrong), the smoother does not carry
    the jump backwards: the frames before are smoothed as the prefix alone, those after as a sequence that
    starts there."""
    p, k = _restarting(31)
    filtered = filter_sequence(p, noise="fixed")
    assert (
        not filtered.accepted[80:k].any()
        and np.abs(filtered.poses[k] - se3.from_pose_vector(p.apr_pose[k])).max() < 1e-12
    )
    assert restarted(filtered.accepted[None], filtered.poses[None], filtered.poses[None]).sum() == 0  # needs priors
    smoothed = smooth_sequence(p, noise="fixed")
    np.testing.assert_allclose(smoothed.poses[:k], smooth_sequence(_cut(p, 0, k), noise="fixed").poses, atol=1e-12)
    np.testing.assert_allclose(smoothed.poses[k:], smooth_sequence(_cut(p, k, len(p)), noise="fixed").poses, atol=1e-9)
    before = translation_errors(smoothed.poses[60:80], se3.from_pose_vector(p.gt_pose[60:80])).mean()
    assert before < 0.1  # the 1 m jump is not spread into the frames before it


def test_an_apr_alone_restarts_break_its_smoothers_chain():
    """The constant-velocity prior's smoother breaks at a restart too (here after three rejections)."""
    p, _ = _restarting(41)
    alone = dataclasses.replace(p, rpr_pose=None, rpr_log_var=None)
    filtered = filter_sequence(alone, noise="fixed", reinit_after=3)
    at_apr = np.abs(filtered.poses - se3.from_pose_vector(alone.apr_pose)).max(axis=(1, 2)) < 1e-12
    k = int(np.flatnonzero(at_apr & ~filtered.accepted)[0])  # the restart: the APR taken, not accepted
    assert 80 < k < 90
    smoothed = smooth_sequence(alone, noise="fixed", reinit_after=3)
    prefix = dataclasses.replace(_cut(p, 0, k), rpr_pose=None, rpr_log_var=None)
    np.testing.assert_allclose(smoothed.poses[:k], smooth_sequence(prefix, noise="fixed").poses, atol=1e-9)
