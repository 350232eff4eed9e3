"""Whole-sequence filtering and smoothing on simulated networks with honest covariances."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from vkfpos_filter import InputError
from vkfpos_filter.data.predictions import Predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.metrics import nees, rotation_errors, translation_errors
from vkfpos_filter.fusion.sequences import dead_reckoning, filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.workflows.calibration import calibrate

RUNS = 200
FRAMES = 80


@pytest.fixture(scope="module")
def monte_carlo():
    """RUNS independent simulated sequences (same length) with consistent covariances."""
    batch, truths = [], []
    for run in range(RUNS):
        t, T = handheld_trajectory(FRAMES, seed=run)
        batch.append(simulate_predictions(t, T, seed=10_000 + run))
        truths.append(T)
    return batch, np.stack(truths)


def _band(samples, dof):
    """95 % band of the mean of `samples` chi-square variables with `dof` dof."""
    return chi2.ppf(0.025, samples * dof) / samples, chi2.ppf(0.975, samples * dof) / samples


def _average_nees(trajectories, truths):
    return np.stack([nees(tr.poses, tr.covs, T) for tr, T in zip(trajectories, truths, strict=True)])


@pytest.mark.parametrize("method", [filter_sequence, smooth_sequence])
def test_monte_carlo_nees_is_consistent(monte_carlo, method):
    batch, truths = monte_carlo
    values = _average_nees(method(batch, gate=None, noise="fixed"), truths)  # (RUNS, FRAMES)
    low, high = _band(RUNS, 6)
    per_frame = values.mean(axis=0)
    inside = np.mean((per_frame >= low) & (per_frame <= high))
    assert low <= per_frame.mean() <= high, per_frame.mean()
    assert inside >= 0.8, inside


def test_monte_carlo_nis_is_consistent(monte_carlo):
    batch, _ = monte_carlo
    nis = np.stack([tr.nis for tr in filter_sequence(batch, gate=None)])[:, 1:]  # frame 0 initializes
    low, high = _band(RUNS, 6)
    per_frame = nis.mean(axis=0)
    assert low <= per_frame.mean() <= high
    assert np.mean((per_frame >= low) & (per_frame <= high)) >= 0.8


def test_overconfident_apr_is_detected_by_nees(monte_carlo):
    batch, truths = monte_carlo
    values = _average_nees(filter_sequence(batch[:40], gate=None, apr_scale=0.1), truths[:40])
    assert values.mean() > _band(40, 6)[1] * 1.5


def _median_errors(trajectory, truth):
    return np.median(translation_errors(trajectory.poses, truth)), np.median(rotation_errors(trajectory.poses, truth))


@pytest.fixture(scope="module")
def long_sequence():
    t, T = handheld_trajectory(900, seed=3)
    return simulate_predictions(t, T, seed=4), T


def test_filter_beats_each_input_and_smoother_beats_filter(long_sequence):
    p, T = long_sequence
    apr = _median_errors(single_shot(p), T)
    rpr = _median_errors(dead_reckoning(p), T)
    ekf = _median_errors(filter_sequence(p), T)
    rts = _median_errors(smooth_sequence(p), T)
    for i in range(2):
        assert ekf[i] < 0.5 * apr[i]
        assert ekf[i] < 0.5 * rpr[i]
        assert rts[i] < 0.9 * ekf[i]


def test_gating_protects_against_gross_outliers():
    t, T = handheld_trajectory(900, seed=5)
    clean = simulate_predictions(t, T, seed=6)
    dirty = simulate_predictions(t, T, seed=6, outlier_rate=0.05)
    reference = np.median(translation_errors(filter_sequence(clean).poses, T))
    gated = np.median(translation_errors(filter_sequence(dirty).poses, T))
    ungated = np.median(translation_errors(filter_sequence(dirty, gate=None).poses, T))
    assert gated <= 1.10 * reference
    assert ungated > 1.10 * reference
    rejected = ~filter_sequence(dirty).accepted
    assert rejected.sum() >= 0.8 * 0.05 * len(t)


def test_iekf_and_ukf_agree_with_ekf_on_small_residuals(long_sequence):
    p, T = long_sequence
    ekf = filter_sequence(p, noise="fixed")
    iekf = filter_sequence(p, iterations=3, noise="fixed")
    ukf = filter_sequence(p, estimator="ukf", noise="fixed")
    assert np.abs(translation_errors(iekf.poses, ekf.poses)).max() < 1e-3
    assert np.abs(translation_errors(ukf.poses, ekf.poses)).max() < 1e-2
    assert np.median(rotation_errors(ukf.poses, ekf.poses)) < 0.05
    assert np.allclose(np.median(ukf.nis[1:]), np.median(ekf.nis[1:]), rtol=0.05)


def test_ukf_smoother_runs_and_improves(long_sequence):
    p, T = long_sequence
    filtered = _median_errors(filter_sequence(p, estimator="ukf", noise="fixed"), T)
    smoothed = _median_errors(smooth_sequence(p, estimator="ukf", noise="fixed"), T)
    assert smoothed[0] < filtered[0] and smoothed[1] < filtered[1]


def test_sparse_apr_and_late_first_measurement():
    t, T = handheld_trajectory(300, seed=7)
    p = simulate_predictions(t, T, seed=8, apr_every=10)
    valid = p.apr_valid.copy()
    valid[:25] = False  # the first absolute measurement comes at frame 30
    p = Predictions(
        p.timestamps,
        np.where(valid[:, None], p.apr_pose, np.nan),
        p.apr_log_var,
        p.rpr_pose,
        p.rpr_log_var,
        valid,
        p.gt_pose,
    )
    for method in (filter_sequence, smooth_sequence):
        tr = method(p)
        assert np.all(np.isfinite(tr.poses)) and len(tr) == 300
        assert np.all(np.linalg.eigvalsh(tr.covs) > 0)
        # frames before the first APR are dead-reckoned backwards: their error grows away from frame 30
        err = translation_errors(tr.poses, T)
        assert err[:30].mean() < 1.0
        assert tr.accepted[30] and not tr.accepted[:30].any()
    smoothed, filtered = smooth_sequence(p), filter_sequence(p)
    assert np.median(translation_errors(smoothed.poses, T)) < np.median(translation_errors(filtered.poses, T))


def test_batched_sequences_equal_single_runs(monte_carlo):
    batch, _ = monte_carlo
    together = smooth_sequence(batch[:6], noise="fixed")
    for p, tr in zip(batch[:6], together, strict=True):
        alone = smooth_sequence(p, noise="fixed")
        assert np.abs(alone.poses - tr.poses).max() <= 1e-12
        assert np.abs(alone.covs - tr.covs).max() <= 1e-12
    with pytest.raises(InputError, match="one length"):
        filter_sequence([batch[0], single_cut(batch[1])])


def test_a_batch_may_mix_block_and_per_axis_log_variances(monte_carlo):
    batch, _ = monte_carlo
    per_axis = dataclasses.replace(batch[1], apr_log_var=np.repeat(batch[1].apr_log_var, 3, axis=1) + [0, 0.5, 1] * 2)
    mixed = filter_sequence([batch[0], per_axis], apr_scale=(2.0, 0.5), noise="fixed")
    for p, tr in zip([batch[0], per_axis], mixed, strict=True):
        alone = filter_sequence(p, apr_scale=(2.0, 0.5), noise="fixed")
        assert np.abs(alone.poses - tr.poses).max() <= 1e-12
        assert np.abs(alone.covs - tr.covs).max() <= 1e-12
    assert np.abs(mixed[1].covs - filter_sequence(batch[1], apr_scale=(2.0, 0.5), noise="fixed").covs).max() > 1e-6


def single_cut(p):
    return Predictions(p.timestamps[:-1], p.apr_pose[:-1], p.apr_log_var[:-1], p.rpr_pose[:-1], p.rpr_log_var[:-1])


def test_calibration_recovers_variance_scales():
    t, T = handheld_trajectory(1500, seed=9)
    honest = simulate_predictions(t, T, seed=10)
    # the network claims variances 4x too small for the APR and 10x too large for the RPR
    p = Predictions(
        honest.timestamps,
        honest.apr_pose,
        honest.apr_log_var - np.log(4.0),
        honest.rpr_pose,
        honest.rpr_log_var + np.log(10.0),
        gt_pose=honest.gt_pose,
    )
    result = calibrate(p)
    assert result.apr_scale == pytest.approx(4.0, rel=0.15)
    assert result.rpr_scale == pytest.approx(0.1, rel=0.15)
    assert abs(result.apr_nees_after - 6) < 0.5 < abs(result.apr_nees_before - 6)
    assert abs(result.filter_nees_after - 6) < abs(result.filter_nees_before - 6)
    blocks = calibrate(p, per_block=True)
    assert blocks.apr_scale == pytest.approx((4.0, 4.0), rel=0.2)
    calibrated = filter_sequence(p, apr_scale=result.apr_scale, rpr_scale=result.rpr_scale, noise="fixed")
    raw = filter_sequence(p, noise="fixed")
    assert np.median(translation_errors(calibrated.poses, T)) < np.median(translation_errors(raw.poses, T))


def test_calibration_needs_ground_truth(long_sequence):
    p, _ = long_sequence
    with pytest.raises(InputError, match="gt_pose"):
        calibrate(Predictions(p.timestamps, p.apr_pose, p.apr_log_var, p.rpr_pose, p.rpr_log_var))


def test_unknown_estimator(long_sequence):
    with pytest.raises(InputError, match="estimator"):
        filter_sequence(long_sequence[0], estimator="pf")


def test_single_frame_sequence():
    t, T = handheld_trajectory(1, seed=11)
    p = simulate_predictions(t, T, seed=12)
    for method in (filter_sequence, smooth_sequence, dead_reckoning):
        tr = method(p)
        assert tr.poses.shape == (1, 4, 4)
        assert np.allclose(tr.poses[0], se3.from_pose_vector(p.apr_pose[0]))
