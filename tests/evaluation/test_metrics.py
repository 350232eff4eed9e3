"""Metrics on hand-checkable cases and against independent re-implementations of evo's definitions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vkfpos_filter import InputError
from vkfpos_filter.datasets.simulation import handheld_trajectory
from vkfpos_filter.evaluation.metrics import (
    align,
    ate,
    calibration_summary,
    nees,
    rotation_errors,
    rpe,
    rpe_pairs,
    success_rates,
    summarize,
    translation_errors,
    umeyama,
)
from vkfpos_filter.lie import se3


def _noisy(T, rng, t_sigma=0.05, r_sigma=0.02):
    return T @ se3.exp(
        np.concatenate((t_sigma * rng.normal(size=(len(T), 3)), r_sigma * rng.normal(size=(len(T), 3))), 1)
    )


def test_known_offsets_and_rotations():
    T_true = se3.identity((3,))
    T_est = T_true.copy()
    T_est[0, :3, 3] = [0.3, 0.4, 0.0]  # 0.5 m
    T_est[1, :3, :3] = Rotation.from_euler("z", 10, degrees=True).as_matrix()
    T_est[2, :3, :3] = Rotation.from_euler("x", 179.9, degrees=True).as_matrix()
    assert np.allclose(translation_errors(T_est, T_true), [0.5, 0.0, 0.0])
    assert np.allclose(rotation_errors(T_est, T_true), [0.0, 10.0, 179.9], atol=1e-9)


def test_rotation_error_equals_quaternion_formula():
    rng = np.random.default_rng(0)
    q1, q2 = Rotation.random(100, random_state=1), Rotation.random(100, random_state=2)
    T1 = se3.from_rotation_translation(q1.as_matrix(), np.zeros((100, 3)))
    T2 = se3.from_rotation_translation(q2.as_matrix(), np.zeros((100, 3)))
    dot = np.abs(np.sum(q1.as_quat() * q2.as_quat(), axis=1))
    assert np.allclose(rotation_errors(T1, T2), np.degrees(2 * np.arccos(np.clip(dot, 0, 1))), atol=1e-6)
    del rng


def test_summaries_and_success_rates():
    s = summarize([1.0, 2.0, 3.0, 4.0])
    assert s["median"] == 2.5 and s["mean"] == 2.5 and s["max"] == 4.0
    assert s["rmse"] == pytest.approx(np.sqrt(7.5))
    rates = success_rates([0.01, 0.2, 0.4, 6.0], [1.0, 1.0, 4.0, 1.0])
    assert rates == {"0.05m,5deg": 0.25, "0.25m,2deg": 0.5, "0.5m,5deg": 0.75, "5m,10deg": 0.75}
    assert success_rates([0.1], [1.0], thresholds=((0.2, 3),)) == {"0.2m,3deg": 1.0}


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_known_transform_and_scale(with_scale):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 3))
    R = Rotation.random(random_state=4).as_matrix()
    t, s = np.array([1.0, -2.0, 0.5]), (2.5 if with_scale else 1.0)
    y = s * x @ R.T + t
    R_hat, t_hat, s_hat = umeyama(x, y, with_scale=with_scale)
    assert np.allclose(R_hat, R, atol=1e-12) and np.allclose(t_hat, t, atol=1e-12) and s_hat == pytest.approx(s)


def test_alignment_removes_a_rigid_offset_and_ate_is_rmse():
    rng = np.random.default_rng(5)
    _, T = handheld_trajectory(200, seed=1)
    offset = se3.exp(np.array([1.0, 2.0, 3.0, 0.1, -0.2, 0.3]))
    T_est = offset @ T
    assert ate(T_est, T, "se3") < 1e-10
    assert ate(T_est, T, "none") > 1.0
    scaled = offset @ T.copy()
    scaled[:, :3, 3] *= 2.0
    assert ate(scaled, T, "sim3") < 1e-10 and ate(scaled, T, "se3") > 0.1
    noisy = _noisy(T, rng)
    assert ate(noisy, T) == pytest.approx(np.sqrt(np.mean(translation_errors(noisy, T) ** 2)))
    # only the first 50 poses are right: aligning on them alone recovers the offset exactly
    T_est[50:, :3, 3] += 1.0
    aligned = align(T_est, T, "se3", n_align=50)
    assert np.allclose(aligned[:50], T[:50], atol=1e-9)
    assert not np.allclose(align(T_est, T, "se3")[:50], T[:50], atol=1e-3)


def _evo_rpe(P, Q, pairs):
    """evo's RPE written out independently: E = inv(inv(Q_i) Q_j) inv(P_i) P_j."""
    t, r = [], []
    for i, j in pairs:
        E = np.linalg.inv(np.linalg.inv(Q[i]) @ Q[j]) @ (np.linalg.inv(P[i]) @ P[j])
        t.append(np.linalg.norm(E[:3, 3]))
        r.append(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))
    return np.array(t), np.array(r)


def _evo_path_pairs(Q, delta):
    ids, path, previous = [], 0.0, Q[0]
    for i, pose in enumerate(Q):
        path += np.linalg.norm(pose[:3, 3] - previous[:3, 3])
        previous = pose
        if path >= delta:
            ids.append(i)
            path = 0.0
    return list(zip(ids, ids[1:], strict=False))


def test_rpe_matches_evo_definitions():
    rng = np.random.default_rng(6)
    _, Q = handheld_trajectory(300, seed=2)
    P = _noisy(Q, rng)
    for delta in (1, 7):
        pairs = [(i, i + delta) for i in range(0, 300, delta) if i + delta < 300]
        assert np.array_equal(rpe_pairs(Q, delta), pairs)
        ours = rpe(P, Q, delta)
        theirs = _evo_rpe(P, Q, pairs)
        assert np.allclose(ours[0], theirs[0], atol=1e-9) and np.allclose(ours[1], theirs[1], atol=1e-9)
    pairs = _evo_path_pairs(Q, 0.5)
    assert np.array_equal(rpe_pairs(Q, 0.5, "m"), pairs)
    ours, theirs = rpe(P, Q, 0.5, "m"), _evo_rpe(P, Q, pairs)
    assert np.allclose(ours[0], theirs[0], atol=1e-9) and np.allclose(ours[1], theirs[1], atol=1e-9)
    with pytest.raises(InputError, match="no pair"):
        rpe(P, Q, 1000)


def test_ape_matches_evo_definitions():
    rng = np.random.default_rng(7)
    _, Q = handheld_trajectory(100, seed=3)
    P = _noisy(Q, rng)
    trans = np.linalg.norm(Q[:, :3, 3] - P[:, :3, 3], axis=1)
    angle = [
        np.degrees(Rotation.from_matrix((np.linalg.inv(p) @ q)[:3, :3]).magnitude()) for p, q in zip(P, Q, strict=True)
    ]
    assert np.allclose(translation_errors(P, Q), trans, atol=1e-12)
    assert np.allclose(rotation_errors(P, Q), angle, atol=1e-9)


def test_nees_and_calibration_summary():
    rng = np.random.default_rng(8)
    n = 20_000
    C = np.diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    L = np.linalg.cholesky(C)
    T_est = se3.identity((n,))
    T_true = se3.exp(rng.standard_normal((n, 6)) @ L.T)
    values = nees(T_est, np.broadcast_to(C, (n, 6, 6)), T_true)
    assert values.mean() == pytest.approx(6.0, rel=0.05)
    summary = calibration_summary(values)
    for region in summary["regions"].values():
        assert region["observed"] == pytest.approx(region["ideal"], abs=0.02)
    overconfident = calibration_summary(values * 4)
    assert overconfident["regions"]["1sigma"]["observed"] < 0.4


def test_benchmark_presets_compare_strictly_and_count_missing_frames_as_failures(tmp_path, capsys):
    """hloc's and ACE's thresholds exactly, compared with <; a frame of the ground truth without an estimate
    fails every threshold and enters the medians as an infinite error (counted under `missing`); without a
    preset the missing frames are only counted; the upper median is sorted[N // 2]."""
    import json

    from vkfpos_filter.cli import main
    from vkfpos_filter.data.trajectory import Trajectory
    from vkfpos_filter.data.trajectory_io import write_trajectory
    from vkfpos_filter.evaluation.metrics import THRESHOLD_PRESETS, median, parse_thresholds
    from vkfpos_filter.evaluation.reports import evaluate

    assert parse_thresholds("hloc") == (((0.01, 1.0), (0.02, 2.0), (0.03, 3.0), (0.05, 5.0), (0.25, 2.0),
                                         (0.5, 5.0), (5.0, 10.0)), True)  # fmt: skip
    assert parse_thresholds("ace") == (((0.1, 5.0), (0.05, 5.0), (0.02, 2.0), (0.01, 1.0)), True)
    assert parse_thresholds("0.05,5;0.1,10") == (((0.05, 5.0), (0.1, 10.0)), False)
    for bad in ("0.05", "x,y", "-1,5", ""):
        with pytest.raises(InputError, match="--thresholds"):
            parse_thresholds(bad)
    values = np.random.default_rng(0).random(10)
    assert median(values, "upper") == np.sort(values)[5] and median(values) == np.median(values)
    t = np.arange(10) / 10.0
    T = np.tile(np.eye(4), (10, 1, 1))
    moved = T.copy()
    moved[:, 0, 3] = [0.01] * 4 + [0.05] * 4 + [0.2] * 2  # errors exactly at thresholds, and beyond
    gt, est = Trajectory(t, T), Trajectory(t[:8], moved[:8])  # the last two frames have no estimate
    plain = evaluate(est, gt)
    assert plain["missing"] == 2 and not plain["missing_are_failures"] and plain["success_rates"]["0.05m,5deg"] == 1.0
    hloc = evaluate(est, gt, thresholds="hloc")
    assert set(hloc["success_rates"]) == {f"{m:g}m,{d:g}deg" for m, d in THRESHOLD_PRESETS["hloc"]}
    assert hloc["success_rates"]["0.05m,5deg"] == pytest.approx(0.4)  # 4 of 10 under 5 cm strictly
    assert hloc["success_rates"]["0.01m,1deg"] == 0.0  # 0.01 is not < 0.01
    assert hloc["translation_m"]["median"] == pytest.approx(0.05) and hloc["missing_are_failures"]
    upper = evaluate(est, gt, thresholds="ace", median="upper")
    assert upper["translation_m"]["median"] == pytest.approx(0.05) and upper["median"] == "upper"
    write_trajectory(tmp_path / "gt.tum", gt)
    write_trajectory(tmp_path / "est.tum", est)
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum"), "--thresholds", "hloc",
                 "--median", "upper", "--json", "-"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert report["missing"] == 2 and report["success_rates"]["5m,10deg"] == pytest.approx(0.8)
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum"), "--median", "upper"]) == 0
    out = capsys.readouterr().out
    assert "2 frame(s) of the ground truth without an estimate: not counted" in out and "sorted[N // 2]" in out
    assert main(["compare", str(tmp_path / "est.tum"), "--gt", str(tmp_path / "gt.tum"), "--thresholds", "ace",
                 "--median", "upper"]) == 0  # fmt: skip
    assert "upper median (m)" in capsys.readouterr().out
