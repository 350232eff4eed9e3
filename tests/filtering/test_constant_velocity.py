"""An APR alone: the constant-velocity prior on SE(3) — its Jacobians, the compiled pass against the numpy
reference, consistency by Monte Carlo, accuracy on a real path, and the way in from files, models and
the command line."""

import dataclasses

import _onnx_models as build
import numpy as np
import pytest
from _helpers import FIXTURES, numerical_jacobian

from vkfpos_filter import InputError
from vkfpos_filter._kernels.constant_velocity import cv_forward as compiled_forward
from vkfpos_filter._kernels.lie import pose_inputs
from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import Predictions, load_predictions, save_predictions
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.simulation import simulate_predictions
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.evaluation.metrics import nees, rotation_errors, translation_errors
from vkfpos_filter.filtering.constant_velocity import cv_forward, cv_smooth
from vkfpos_filter.filtering.forward import gate_threshold
from vkfpos_filter.fusion.sequences import dead_reckoning, filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.noise.motion import MotionNoise

EXCERPT = FIXTURES / "freiburg1_xyz-groundtruth-first400.txt"


def _apr_only(p):
    return dataclasses.replace(p, rpr_pose=None, rpr_log_var=None)


@pytest.fixture(scope="module")
def real_path():
    """TUM fr1/xyz (400 real poses at 30 Hz) with a heteroscedastic APR and 5 % gross outliers."""
    trajectory = read_trajectory(EXCERPT)
    t, T = trajectory.timestamps, trajectory.poses
    return _apr_only(simulate_predictions(t, T, seed=41, heteroscedastic=1.0, outlier_rate=0.05)), T


def _inputs(p):
    Z, R = pose_inputs(p.apr_pose[None], np.repeat(np.exp(p.apr_log_var)[None], 3, axis=-1))
    return Z, R, p.apr_valid[None].copy(), np.diff(p.timestamps)[None]


def test_the_motion_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    X, v, dt = se3.exp(rng.normal(size=6)), rng.normal(size=6), 0.2

    def propagate(e):  # the error after the motion, as a function of the error before: (dx, dv) -> (dx', dv')
        X_true, v_true = X @ se3.exp(e[:6]), v + e[6:]
        X_next = X @ se3.exp(v * dt)
        return np.concatenate((se3.log(se3.inverse(X_next) @ X_true @ se3.exp(v_true * dt)), v_true - v))

    xi = v * dt
    F = np.eye(12)
    F[:6, :6] = se3.adjoint(se3.inverse(se3.exp(xi)))
    F[:6, 6:] = se3.right_jacobian(xi) * dt
    assert np.allclose(numerical_jacobian(propagate, np.zeros(12)), F, atol=1e-7)
    # and the pass itself builds this F (index 1: the motion into frame 1)
    Z = np.stack([X, X @ se3.exp(xi)])[None]
    forward = cv_forward(Z, np.tile(np.eye(6) * 1e-4, (1, 2, 1, 1)), np.ones((1, 2), bool), np.array([[dt]]), (1, 1))
    assert forward.F.shape == (1, 2, 12, 12) and np.allclose(forward.F[0, 1, 6:, 6:], np.eye(6))


def test_the_compiled_pass_equals_the_numpy_reference(real_path):
    p, _ = real_path
    Z, R, valid, dt = _inputs(p)
    valid[0, :7] = False  # a late first measurement
    valid[0, 100:130] = False  # and a gap
    batch = (
        np.concatenate([Z, Z]),
        np.concatenate([R, 2 * R]),
        np.concatenate([valid, valid]),
        np.concatenate([dt, dt]),
    )
    for options in ({"threshold": gate_threshold(0.999), "reinit_after": 3}, {}):
        ours, theirs = compiled_forward(*batch, (1.0, 0.3), **options), cv_forward(*batch, (1.0, 0.3), **options)
        for name, a, b in zip(ours._fields, ours, theirs, strict=True):
            if a.dtype == bool:
                assert np.array_equal(a, b), name
            else:
                assert np.allclose(a, b, atol=1e-9, rtol=1e-9, equal_nan=True), name
    assert np.array_equal(np.isfinite(ours.nis), batch[2]) and not (ours.accepted & ~batch[2]).any()


def _constant_velocity_truth(rng, n, dt, q):
    """A path drawn from the model itself: white-noise acceleration of densities q on the body velocity."""
    X, v = np.eye(4), np.concatenate((rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)))
    Qc = np.zeros((12, 12))
    for i in range(6):
        qi = q[0] if i < 3 else q[1]
        Qc[i, i], Qc[i, i + 6], Qc[i + 6, i], Qc[i + 6, i + 6] = qi * dt**3 / 3, qi * dt**2 / 2, qi * dt**2 / 2, qi * dt
    L = np.linalg.cholesky(Qc)
    poses = [X]
    for _ in range(n - 1):
        a_b = L @ rng.normal(size=12)
        X = X @ se3.exp(v * dt + a_b[:6])
        v = v + a_b[6:]
        poses.append(X)
    return np.stack(poses)


def test_filter_and_smoother_are_consistent_by_monte_carlo():
    rng = np.random.default_rng(3)
    n, dt, q, runs = 120, 1 / 30, (0.5, 0.2), 60
    filtered, smoothed = [], []
    for _ in range(runs):
        T = _constant_velocity_truth(rng, n, dt, q)
        p = _apr_only(
            simulate_predictions(np.arange(n) * dt, T, apr_sigma=(0.1, 0.03), seed=int(rng.integers(1 << 30)))
        )
        f, s = filter_sequence(p, noise="fixed", acceleration=q), smooth_sequence(p, noise="fixed", acceleration=q)
        filtered.append(nees(f.poses[20:], f.covs[20:], T[20:]))
        smoothed.append(nees(s.poses[20:], s.covs[20:], T[20:]))
    for values in (filtered, smoothed):
        mean = np.mean(values)
        assert 5.6 < mean < 6.4, mean  # chi-square with 6 dof; 6000 frames, correlated within a run


def test_accuracy_on_a_real_path_with_given_or_learned_noise(real_path):
    p, T = real_path
    apr = np.median(translation_errors(single_shot(p).poses, T[p.apr_valid]))
    apr_rotation = np.median(rotation_errors(single_shot(p).poses, T[p.apr_valid]))
    pose_only = dataclasses.replace(p, apr_log_var=None)  # a network without a variance output
    for predictions, noise in ((p, "fixed"), (p, "adaptive"), (pose_only, "adaptive")):
        f, s = filter_sequence(predictions, noise=noise), smooth_sequence(predictions, noise=noise)
        assert np.median(translation_errors(f.poses, T)) <= 0.6 * apr, noise
        assert np.median(translation_errors(s.poses, T)) <= 0.4 * apr, noise
        assert np.median(rotation_errors(s.poses, T)) <= 0.5 * apr_rotation, noise
        assert isinstance(f.noise, MotionNoise) and f.noise.learned == (noise == "adaptive")
        assert np.all(np.linalg.eigvalsh(s.covs)[:, 0] > 0) and np.isfinite(s.poses).all()
    # learned on the data, the covariances are honest where the given ones are: NEES near 6
    s = smooth_sequence(p)
    assert 3 < np.mean(nees(s.poses, s.covs, T)) < 9
    assert 0.5 < s.noise.apr[0] < 2 and 0.5 < s.noise.apr[1] < 2  # the APR reported its variances honestly


def test_the_causal_filter_does_not_look_ahead(real_path):
    p, _ = real_path
    changed = p.apr_pose.copy()
    changed[250:] += 0.3
    a, b = filter_sequence(p), filter_sequence(dataclasses.replace(p, apr_pose=changed))
    assert np.abs(a.poses[:250] - b.poses[:250]).max() <= 1e-12
    assert np.abs(a.poses[250:] - b.poses[250:]).max() > 0.01


def test_frames_before_the_first_apr_are_recovered_by_the_smoother(real_path):
    p, T = real_path
    valid = p.apr_valid.copy()
    valid[:15] = False
    late = dataclasses.replace(p, apr_pose=np.where(valid[:, None], p.apr_pose, np.nan), apr_valid=valid)
    f, s = filter_sequence(late, noise="fixed"), smooth_sequence(late, noise="fixed")
    assert np.isfinite(f.poses).all() and not f.accepted[:15].any()
    assert np.trace(f.covs[0, :3, :3]) > 10 * np.trace(s.covs[0, :3, :3])  # the filter knew nothing yet
    assert np.median(translation_errors(s.poses[:15], T[:15])) < 0.2


def test_predictions_without_rpr_round_trip_and_are_refused_where_an_rpr_is_needed(tmp_path, real_path):
    p, _ = real_path
    save_predictions(tmp_path / "apr.npz", p)
    back = load_predictions(tmp_path / "apr.npz")
    assert back.rpr_pose is None and not back.has_rpr and np.array_equal(back.apr_pose, p.apr_pose)
    with np.load(tmp_path / "apr.npz") as archive:
        assert "rpr_pose" not in archive.files
    with pytest.raises(InputError, match="RPR dead-reckoning needs relative poses"):
        dead_reckoning(p)
    with pytest.raises(InputError, match="runs the EKF"):
        filter_sequence(p, estimator="ukf")
    with pytest.raises(InputError, match="`rpr_log_var` is given without `rpr_pose`"):
        Predictions(p.timestamps, p.apr_pose, p.apr_log_var, None, np.zeros((len(p) - 1, 2)))
    t, T = p.timestamps, read_trajectory(EXCERPT).poses
    with pytest.raises(InputError, match="mixes sequences with and without RPR"):
        filter_sequence([p, simulate_predictions(t, T, seed=1)])
    with pytest.raises(InputError, match="acceleration"):
        filter_sequence(p, acceleration=(1.0, -1.0))


def test_a_batch_equals_single_runs(real_path):
    p, _ = real_path
    q = dataclasses.replace(p, apr_pose=p.apr_pose + 0.02)
    together = smooth_sequence([p, q], noise="fixed")
    for alone, tr in zip((smooth_sequence(p, noise="fixed"), smooth_sequence(q, noise="fixed")), together, strict=True):
        assert np.abs(alone.poses - tr.poses).max() <= 1e-12 and np.abs(alone.covs - tr.covs).max() <= 1e-12


def test_cv_smooth_improves_on_the_filter_and_keeps_covariances_bounded(real_path):
    p, T = real_path
    Z, R, valid, dt = _inputs(p)
    forward = compiled_forward(Z, R, valid, dt, (1.0, 1.0), threshold=gate_threshold(0.999), reinit_after=10)
    X, v, P = cv_smooth(forward)
    assert v.shape == (1, len(p), 6) and P.shape == (1, len(p), 12, 12)
    assert np.median(translation_errors(X[0], T)) < np.median(translation_errors(forward.X[0], T))
    assert np.all(np.trace(P[0], axis1=1, axis2=2) <= 2.0 * np.trace(forward.P[0], axis1=1, axis2=2) * 1.5)


def test_an_apr_alone_runs_in_all_three_modes_from_the_command_line(tmp_path, capsys):
    data = write_dataset(tmp_path / "data", frames=12, sequences=1, seed=2, size=(32, 24), progress=False)
    models = tmp_path / "models"
    models.mkdir()
    build.encoder(models / "encoder.onnx")
    build.apr_head(models / "apr_head.onnx", log_var="none")  # pose-only, no RPR at all
    for mode in ("single", "filter", "smooth"):
        out = tmp_path / f"{mode}.tum"
        assert main(["run", "--models", str(models), str(data), "-o", str(out), "--mode", mode, "--quiet", "-v",
                     "--predictions", str(tmp_path / f"{mode}.npz")]) == 0  # fmt: skip
        assert len(read_trajectory(out)) == 12
    printed = capsys.readouterr().out
    assert "constant-velocity prior (no RPR)" in printed
    predictions = load_predictions(tmp_path / "filter.npz")
    assert predictions.rpr_pose is None and predictions.apr_log_var is None
    assert main(["filter", str(tmp_path / "filter.npz"), "-o", str(tmp_path / "again.tum"), "--smooth"]) == 0
    assert "RPR dead-reckoning" not in capsys.readouterr().out
