"""Steps without a relative pose (``rpr_valid`` False): the file round trip, and the bridge of the filter,
the smoother and dead-reckoning (bridging.bridged_motion), consistent by Monte Carlo, alike in numpy and
compiled."""

import dataclasses

import numpy as np
import pytest

from vkfpos_filter.data.predictions import load_predictions, save_predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.errors import FileFormatError
from vkfpos_filter.evaluation.metrics import nees
from vkfpos_filter.fusion.bridging import VAGUE_MOTION_VAR, bridged_motion
from vkfpos_filter.fusion.sequences import dead_reckoning, filter_sequence, smooth_sequence


def _with_gaps(p, seed, share=0.15):
    """Predictions with about ``share`` of the steps missing, in gaps of 1 to 5 steps."""
    rng = np.random.default_rng(seed)
    valid = np.ones(len(p) - 1, bool)
    while (~valid).mean() < share:
        start = int(rng.integers(10, len(valid) - 6))
        valid[start : start + int(rng.integers(1, 6))] = False
    rpr = np.where(valid[:, None], p.rpr_pose, np.nan)
    return dataclasses.replace(p, rpr_pose=rpr, rpr_valid=valid)


def test_the_file_keeps_missing_steps_as_nan_and_reads_them_back(tmp_path):
    t, T = handheld_trajectory(50, seed=1)
    p = _with_gaps(simulate_predictions(t, T, seed=2), seed=3)
    save_predictions(tmp_path / "p.npz", p)
    with np.load(tmp_path / "p.npz") as raw:
        assert int(raw["format_version"]) == 2
        assert np.isnan(raw["rpr_pose"][~p.rpr_valid]).all() and np.isnan(raw["rpr_log_var"][~p.rpr_valid]).all()
    q = load_predictions(tmp_path / "p.npz")
    assert np.array_equal(q.rpr_valid, p.rpr_valid)
    assert np.allclose(q.rpr_pose[p.rpr_valid], p.rpr_pose[p.rpr_valid])
    arrays = dict(np.load(tmp_path / "p.npz"))
    np.savez(tmp_path / "old.npz", **{k: v for k, v in arrays.items() if k != "rpr_valid"})
    with pytest.raises(FileFormatError, match="rpr_pose.*NaN"):
        load_predictions(tmp_path / "old.npz")  # without rpr_valid the NaN rows are refused, not filtered
    np.savez(tmp_path / "later.npz", **{**arrays, "format_version": np.array(3)})
    with pytest.raises(FileFormatError, match="format_version"):
        load_predictions(tmp_path / "later.npz")


def test_a_bridge_repeats_the_last_motion_with_a_growing_variance_and_looks_back_only():
    rng = np.random.default_rng(4)
    pose = np.cumsum(rng.normal(0.0, 1e-3, size=(40, 6)), axis=0) + 0.01
    var = np.full((40, 6), 1e-8)
    valid = np.ones(40, bool)
    valid[[2, 30, 31, 32]] = False
    bridged, bridged_var = bridged_motion(pose, var, valid)
    assert np.all(bridged[2] == 0.0) and np.all(bridged_var[2] == VAGUE_MOTION_VAR)  # too early to tell
    assert np.array_equal(bridged[30], pose[29]) and np.array_equal(bridged[32], pose[29])
    assert np.all(np.diff(bridged_var[30:33], axis=0) > 0)  # grows with the gap
    later = pose.copy()
    later[33:] += 1.0  # what comes after a gap does not change it
    assert np.array_equal(bridged_motion(later, var, valid)[1][30:33], bridged_var[30:33])
    assert np.array_equal(bridged[valid], pose[valid]) and np.array_equal(bridged_var[valid], var[valid])


def test_bridged_frames_are_consistent_by_monte_carlo():
    """Honest variances, 15 % of the steps missing: the filter's NEES on the frames right after a gap
    stays consistent (chi-square with 6 dof: mean 6), and so does the smoother's."""
    after_gap, smoothed, every = [], [], []
    for seed in range(12):
        t, T = handheld_trajectory(200, seed=100 + seed)
        p = _with_gaps(simulate_predictions(t, T, seed=200 + seed, apr_every=5), seed=300 + seed)
        f = filter_sequence(p, noise="fixed")
        s = smooth_sequence(p, noise="fixed")
        gap_end = np.flatnonzero(~p.rpr_valid[:-1] & p.rpr_valid[1:]) + 1  # the frame each gap ends at
        values = nees(f.poses, f.covs, T)
        after_gap.append(values[gap_end])
        every.append(values)
        smoothed.append(nees(s.poses, s.covs, T)[gap_end])
    assert 3.0 < np.mean(np.concatenate(after_gap)) < 9.0
    assert 3.0 < np.mean(np.concatenate(smoothed)) < 9.0
    assert 4.0 < np.mean(np.concatenate(every)) < 8.5


def test_missing_steps_filter_alike_in_numpy_and_compiled(monkeypatch):
    t, T = handheld_trajectory(120, seed=7)
    p = _with_gaps(simulate_predictions(t, T, seed=8), seed=9)
    out = {}
    for choice in ("numpy", "compiled"):
        monkeypatch.setenv("VKFPOS_KERNELS", choice)
        out[choice] = (filter_sequence(p, noise="fixed"), smooth_sequence(p, noise="fixed"), dead_reckoning(p))
    for a, b in zip(out["numpy"], out["compiled"], strict=True):
        assert np.abs(a.poses - b.poses).max() < 1e-9 and np.abs(a.covs - b.covs).max() < 1e-9 * np.abs(a.covs).max()
    assert np.isfinite(out["numpy"][0].poses).all()


def test_the_adaptive_filter_takes_missing_steps():
    t, T = handheld_trajectory(200, seed=10)
    p = _with_gaps(simulate_predictions(t, T, seed=11), seed=12)
    f = filter_sequence(p)
    assert np.isfinite(f.poses).all() and np.isfinite(f.covs).all()


def test_the_command_line_says_what_was_bridged_and_calibrate_refuses_gaps(tmp_path, capsys):
    from vkfpos_filter.cli import main

    t, T = handheld_trajectory(60, seed=13)
    save_predictions(tmp_path / "p.npz", _with_gaps(simulate_predictions(t, T, seed=14), seed=15))
    assert main(["filter", str(tmp_path / "p.npz"), "-o", str(tmp_path / "o.tum")]) == 0
    assert "without a relative pose (rpr_valid False): bridged" in capsys.readouterr().out
    assert main(["calibrate", str(tmp_path / "p.npz")]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "no relative pose" in err
