"""Noise factors learned from the predictions alone (noise="adaptive"): EM on the smoother, persistent APR
errors, predictions without variances, the causal filter's refits."""

import dataclasses

import numpy as np
import pytest

from vkfpos_filter import InputError
from vkfpos_filter._chi2 import mean_band
from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.metrics import nees, translation_errors
from vkfpos_filter.fusion.adaptive import learn_noise
from vkfpos_filter.fusion.inputs import vector_inputs
from vkfpos_filter.fusion.refit_schedule import FIRST_TAKE_UP
from vkfpos_filter.fusion.sequences import filter_sequence, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.lie.gaussian import pose_vector_covariance, tangent_covariance
from vkfpos_filter.noise.em import map_log_factors
from vkfpos_filter.noise.persistent_errors import persistent_covariance
from vkfpos_filter.noise.residuals import cross_covariances


def _misreported(p, apr_factor, rpr_factor):
    """The same predictions with variances reported ``factor`` times the true ones (per block)."""
    return dataclasses.replace(
        p,
        apr_log_var=p.apr_log_var + np.log(apr_factor),
        rpr_log_var=p.rpr_log_var + np.log(rpr_factor),
    )


def _median_error(trajectory, T):
    return float(np.median(translation_errors(trajectory.poses, T)))


@pytest.fixture(scope="module")
def sequence():
    t, T = handheld_trajectory(800, seed=31)
    return simulate_predictions(t, T, seed=32, heteroscedastic=0.4, outlier_rate=0.02), T


def test_em_recovers_block_factors(sequence):
    p, _ = sequence
    reported = _misreported(p, np.array([0.1, 10.0]), np.array([10.0, 0.1]))
    scales = learn_noise(reported)
    assert scales.identified and max(scales.apr_correlation) < 0.1
    assert scales.apr == pytest.approx((10.0, 0.1), rel=0.1)
    assert scales.rpr == pytest.approx((0.1, 10.0), rel=0.5)  # the RPR's factors are the less identified


@pytest.mark.parametrize("factor", [0.1, 1.0, 10.0])
def test_adaptive_smoother_and_filter_match_the_oracle(sequence, factor):
    """The oracle is the fixed filter given the true variances; measured: within 1 % (smoother) and 2 %
    (filter) on this sequence for every factor."""
    p, T = sequence
    reported = _misreported(p, factor, factor)
    for method, tolerance in ((smooth_sequence, 0.03), (filter_sequence, 0.05)):
        oracle = _median_error(method(p, noise="fixed"), T)
        adaptive = method(reported, noise="adaptive")
        assert _median_error(adaptive, T) <= (1 + tolerance) * oracle
        assert 3.0 < np.mean(nees(adaptive.poses, adaptive.covs, T)) < 12.0


def test_adaptive_costs_nothing_on_calibrated_inputs():
    for seed in (41, 42, 43):
        t, T = handheld_trajectory(500, seed=seed)
        p = simulate_predictions(t, T, seed=seed + 100)
        for method in (filter_sequence, smooth_sequence):
            fixed, adaptive = _median_error(method(p, noise="fixed"), T), _median_error(method(p), T)
            assert adaptive <= 1.02 * fixed


@pytest.mark.parametrize("factor", [0.1, 10.0])
def test_monte_carlo_nees_of_the_adaptive_filter_enters_the_band_and_stays(factor):
    """40 runs of a network whose variances are off by ``factor``, filtered as one batch (one network):
    the per-frame mean NEES over the runs lies in its 95 % band from frame 80 on (the second refit), on
    at least 85 % of the frames (measured: 98 % and 95 %), and its mean over those frames does too."""
    runs, frames = 40, 240
    batch, truths = [], []
    for run in range(runs):
        t, T = handheld_trajectory(frames, seed=500 + run)
        batch.append(_misreported(simulate_predictions(t, T, seed=900 + run), factor, factor))
        truths.append(T)
    per_frame = np.mean([nees(tr.poses, tr.covs, T) for tr, T in zip(filter_sequence(batch), truths, strict=True)], 0)
    low, high = mean_band(runs, 6)
    settled = per_frame[80:]
    assert np.mean((settled >= low) & (settled <= high)) >= 0.85
    assert low <= settled.mean() <= high
    fixed_runs = filter_sequence(batch, noise="fixed")
    fixed = np.mean([nees(tr.poses, tr.covs, T) for tr, T in zip(fixed_runs, truths, strict=True)], 0)
    assert not low <= fixed[80:].mean() <= high  # the networks' own variances are far out


def test_adaptive_filter_is_causal(sequence):
    """The estimate of frame k depends on frames up to k only, refits included."""
    p, _ = sequence
    k = 300
    changed = dataclasses.replace(p, apr_pose=p.apr_pose.copy(), rpr_pose=p.rpr_pose.copy())
    changed.apr_pose[k + 1 :] += 0.5
    changed.rpr_pose[k:] *= 1.5
    a, b = filter_sequence(p), filter_sequence(changed)
    assert np.abs(a.poses[: k + 1] - b.poses[: k + 1]).max() <= 1e-12
    assert np.abs(a.covs[: k + 1] - b.covs[: k + 1]).max() <= 1e-12
    assert np.abs(a.poses[k + 1 :] - b.poses[k + 1 :]).max() > 0.1


def test_persistent_apr_errors_are_found_and_allowed_for():
    """AR(1) APR errors (phi = 0.9) with honest marginal variances: the white-noise filter given them is
    overconfident; the adaptive one finds the persistence, is consistent (the causal filter less so: its
    first refits see too few frames to resolve it) and no less accurate."""
    t, T = handheld_trajectory(900, seed=51)
    p = simulate_predictions(t, T, seed=52, apr_correlation=0.9)
    white = simulate_predictions(t, T, seed=52)
    assert min(learn_noise(p).apr_correlation) > 0.5 and max(learn_noise(white).apr_correlation) < 0.1
    for method, bound in ((filter_sequence, 15.0), (smooth_sequence, 9.0)):
        fixed, adaptive = method(p, noise="fixed"), method(p)
        assert np.mean(nees(fixed.poses, fixed.covs, T)) > 20
        assert np.mean(nees(adaptive.poses, adaptive.covs, T)) < bound
        assert _median_error(adaptive, T) <= _median_error(fixed, T)


def test_persistence_beyond_what_the_rpr_resolves_keeps_the_networks_factors():
    """APR errors nearly constant over the sequence (phi = 0.999): nothing can be learned without ground
    truth, so the factors given stay and the result says it."""
    t, T = handheld_trajectory(400, seed=61)
    p = simulate_predictions(t, T, seed=62, apr_correlation=0.999)
    scales = learn_noise(p, apr_scale=2.0, rpr_scale=(3.0, 4.0))
    assert not scales.identified
    assert scales.apr == (2.0, 2.0) and scales.rpr == (3.0, 4.0)
    fixed = smooth_sequence(p, noise="fixed", apr_scale=2.0, rpr_scale=(3.0, 4.0))
    assert np.array_equal(smooth_sequence(p, apr_scale=2.0, rpr_scale=(3.0, 4.0)).poses, fixed.poses)


def test_unresolved_persistence_widens_the_covariances_by_the_aprs():
    """Twelve sequences whose APR errors are nearly constant (phi = 0.999), with honest marginal variances:
    the estimates stay those of the factors given, their covariances add the APR's
    (persistence.persistent_covariance, from the first refit on for the causal filter), and the NEES comes down
    from over 100 to the chi-square mean (each sequence is about one draw of the offset: the mean of 12
    chi-square(6) draws is 6 +- 1)."""
    batch, truths = [], []
    for i in range(12):
        t, T = handheld_trajectory(300, seed=70 + i)
        batch.append(simulate_predictions(t, T, seed=90 + i, apr_correlation=0.999))
        truths.append(T)
    valid = np.ones((12, 300), bool)
    R = np.stack([tangent_covariance(p.apr_pose, pose_vector_covariance(p.apr_log_var)) for p in batch])
    for method, first in ((filter_sequence, FIRST_TAKE_UP), (smooth_sequence, 0)):
        fixed, adaptive = method(batch, noise="fixed"), method(batch)
        assert all(a.noise is not None and not a.noise.identified for a in adaptive)
        P_fixed, P = np.stack([f.covs for f in fixed]), np.stack([a.covs for a in adaptive])
        np.testing.assert_array_equal(np.stack([a.poses for a in adaptive]), np.stack([f.poses for f in fixed]))
        np.testing.assert_array_equal(P[:, :first], P_fixed[:, :first])  # before the first refit: nothing known
        widened = persistent_covariance(P_fixed, R, valid)[:, first:]
        np.testing.assert_allclose(P[:, first:], widened, rtol=1e-9, atol=1e-12)
        before = np.mean([nees(f.poses, f.covs, T)[first:] for f, T in zip(fixed, truths, strict=True)])
        after = np.mean([nees(a.poses, a.covs, T)[first:] for a, T in zip(adaptive, truths, strict=True)])
        assert before > 100 and 3.0 < after < 9.0


def test_simulated_sigmas_vary_slowly_or_per_frame():
    t, T = handheld_trajectory(1000, seed=73)
    per_frame = simulate_predictions(t, T, seed=74, heteroscedastic=0.3).apr_log_var[:, 0]
    slow = simulate_predictions(t, T, seed=74, heteroscedastic=0.3, sigma_correlation=0.99).apr_log_var[:, 0]
    assert abs(np.corrcoef(per_frame[:-1], per_frame[1:])[0, 1]) < 0.1
    assert np.corrcoef(slow[:-1], slow[1:])[0, 1] > 0.95
    assert 0.4 < np.std(slow) < 0.8  # the same spread, 2 h = 0.6 in log-variance
    with pytest.raises(InputError, match="sigma_correlation"):
        simulate_predictions(t, T, sigma_correlation=1.0)


def test_refits_that_keep_the_factors_share_one_forward_pass(monkeypatch):
    """The causal filter runs one pass for each stretch of refits with the same factors: one in all where
    the APR's persistence is unresolved at every refit (the factors given stay), one a refit where each
    finds new ones (and before the first refit, the factors given)."""
    import vkfpos_filter.fusion.adaptive as adaptive

    ends = []
    forward = adaptive.run_forward
    monkeypatch.setattr(
        adaptive, "run_forward", lambda apr, valid, *a: ends.append(valid.shape[1]) or forward(apr, valid, *a)
    )
    t, T = handheld_trajectory(300, seed=65)
    kept = simulate_predictions(t, T, seed=66, apr_correlation=0.999)
    assert not filter_sequence(kept).noise.identified
    assert ends == [300]  # refits at 40, 80 and 160 kept the factors
    ends.clear()
    moved = _misreported(simulate_predictions(t, T, seed=66), 0.1, 0.1)
    adaptive = filter_sequence(moved)
    assert ends[-4:] == [45, 90, 180, 300]  # each refit found new factors: a pass to each take-up frame
    first = filter_sequence(moved, noise="fixed")  # before the first refit: the factors given
    np.testing.assert_array_equal(adaptive.poses[:40], first.poses[:40])
    assert np.abs(adaptive.poses[40:] - first.poses[40:]).max() > 1e-4


def test_persistent_covariance_takes_the_latest_apr():
    P = np.zeros((1, 5, 6, 6))
    R = np.arange(1.0, 6.0)[None, :, None, None] * np.eye(6)
    valid = np.array([[False, True, False, True, False]])
    widened = persistent_covariance(P, R, valid)[0, :, 0, 0]
    np.testing.assert_array_equal(widened, [2.0, 2.0, 2.0, 4.0, 4.0])  # the first APR's before it


def test_predictions_without_variances(sequence, tmp_path, capsys):
    p, T = sequence
    bare = dataclasses.replace(p, apr_log_var=None, rpr_log_var=None)
    with pytest.raises(InputError, match="no `apr_log_var`.*noise='adaptive'"):
        filter_sequence(bare, noise="fixed")
    oracle = _median_error(smooth_sequence(p, noise="fixed"), T)
    learned = smooth_sequence(bare)
    assert _median_error(learned, T) <= 1.25 * oracle  # no per-frame shape to learn from: a constant one
    assert 3.0 < np.mean(nees(learned.poses, learned.covs, T)) < 12.0
    save_predictions(tmp_path / "bare.npz", bare)
    assert main(["filter", str(tmp_path / "bare.npz"), "-o", str(tmp_path / "x.tum"), "--noise", "fixed"]) == 1
    err = capsys.readouterr().err
    assert "bare.npz: no `apr_log_var`" in err and "--noise adaptive" in err and "Traceback" not in err
    assert not (tmp_path / "x.tum").exists()
    assert main(["filter", str(tmp_path / "bare.npz"), "-o", str(tmp_path / "x.tum"), "-v"]) == 0
    out = capsys.readouterr().out
    assert "learned noise factors" in out and "mean NIS" in out and "mean NEES" in out
    assert "single-shot (APR): mean NEES" not in out  # no variances: no APR consistency to report


def test_cross_covariances_match_the_joint_posterior():
    """C_k = cov(delta_{k+1}, delta_k) of the smoother against the inverse Gauss-Newton Hessian of the
    batch problem at the smoothed poses (the same posterior to first order)."""
    t, T = handheld_trajectory(25, seed=71)
    p = simulate_predictions(t, T, seed=72)
    n = len(p)
    apr, valid, rpr = vector_inputs([p], 1.0, 1.0)
    from vkfpos_filter.fusion.backends import compiled_backend
    from vkfpos_filter.fusion.options import FilterOptions
    from vkfpos_filter.fusion.passes import motion_terms, run_forward, smoothed

    backend = compiled_backend()
    forward = run_forward(apr, valid, rpr, FilterOptions(gate=None, noise="fixed"), True, backend)
    smoothed = smoothed(forward, rpr, backend)
    F = motion_terms(rpr, backend)[0]
    C = cross_covariances(forward.X, smoothed.X, smoothed.P, forward.X_prior, forward.P, forward.P_prior, F)[0]
    Xs = smoothed.X[0]
    Z_inv = se3.inverse(se3.from_pose_vector(p.apr_pose))
    U_inv = se3.inverse(se3.from_pose_vector(p.rpr_pose))
    W_z = np.linalg.inv(np.linalg.cholesky(tangent_covariance(p.apr_pose, pose_vector_covariance(p.apr_log_var))))
    W_u = np.linalg.inv(np.linalg.cholesky(tangent_covariance(p.rpr_pose, pose_vector_covariance(p.rpr_log_var))))

    def residuals(x):
        X = Xs @ se3.exp(x.reshape(n, 6))
        prior = np.einsum("kij,kj->ki", W_z, se3.log(Z_inv @ X))
        between = np.einsum("kij,kj->ki", W_u, se3.log(U_inv @ se3.inverse(X[:-1]) @ X[1:]))
        return np.concatenate((prior.ravel(), between.ravel()))

    h = 1e-6
    J = np.stack([(residuals(h * e) - residuals(-h * e)) / (2 * h) for e in np.eye(6 * n)], axis=1)
    joint = np.linalg.inv(J.T @ J)
    for k in range(n - 1):
        block = joint[6 * (k + 1) : 6 * (k + 2), 6 * k : 6 * (k + 1)]
        assert np.linalg.norm(C[k] - block) <= 0.02 * np.linalg.norm(block)
        marginal = joint[6 * k : 6 * (k + 1), 6 * k : 6 * (k + 1)]
        assert np.linalg.norm(smoothed.P[0, k] - marginal) <= 0.02 * np.linalg.norm(marginal)


def test_map_m_step_solves_its_stationarity_condition():
    rng = np.random.default_rng(3)
    for _ in range(20):
        ratios = rng.gamma(1.5, rng.uniform(0.01, 100.0), size=(int(rng.integers(1, 50)), 2))
        mu = rng.normal(0.0, 3.0, size=2)
        u = map_log_factors(ratios, np.ones(len(ratios), bool), mu)
        m, rbar = 3.0 * len(ratios), ratios.mean(axis=0)
        spread = np.log(10.0)
        slope = -0.5 * m * (1.0 - rbar * np.exp(-u)) - (u - mu) / spread**2
        assert np.abs(slope).max() <= 1e-8 * (1.0 + m)


def test_unknown_noise_model(sequence):
    with pytest.raises(InputError, match="noise model"):
        filter_sequence(sequence[0], noise="vb")


def _step_by_step(f, Z, R, valid, U, Q, skip_missing=False):
    """Run an EKF over tangent inputs (B, N, ...) one frame a call: poses, covariances, NIS (N, B, ...)."""
    f.initialize(Z[:, 0], R[:, 0])
    X, P, nis = [f.pose], [f.cov], [np.full(Z.shape[0], np.nan)]
    for k in range(1, Z.shape[1]):
        f.predict(U[:, k - 1], Q[:, k - 1])
        if skip_missing and not valid[:, k].any():
            nis.append(np.full(Z.shape[0], np.nan))
        else:
            nis.append(f.update(Z[:, k], R[:, k], valid[:, k]).nis)
        X.append(f.pose)
        P.append(f.cov)
    return np.array(X), np.array(P), np.array(nis)


@pytest.mark.parametrize("skip_missing", [False, True])
def test_the_adaptive_ekf_class_equals_the_adaptive_filter_sequence(skip_missing):
    from vkfpos_filter import EKF
    from vkfpos_filter._kernels.lie import pose_inputs

    batch = []
    for seed in (41, 42):
        t, T = handheld_trajectory(170, seed=seed)
        p = simulate_predictions(t, T, seed=seed + 10, outlier_rate=0.05, apr_every=2)
        batch.append(_misreported(p, 0.1, 3.0))  # overconfident APR, underconfident RPR
    reference = filter_sequence(batch, noise="adaptive")  # refits at frames 40, 80 and 160
    apr, valid, rpr = vector_inputs(batch, 1.0, 1.0)
    f = EKF(noise="adaptive")
    X, P, nis = _step_by_step(f, *pose_inputs(*apr), valid, *pose_inputs(*rpr), skip_missing)
    learned = reference[0].noise
    assert np.allclose(f.scales.apr + f.scales.rpr, learned.apr + learned.rpr, rtol=1e-8, atol=0.0)
    assert f.scales.apr[0] > 3.0  # the refits did learn the overconfidence
    for b, trajectory in enumerate(reference):
        assert np.allclose(X[:, b], trajectory.poses, rtol=0.0, atol=1e-9)
        assert np.allclose(P[:, b], trajectory.covs, rtol=1e-7, atol=1e-12)
        assert np.allclose(nis[:, b], trajectory.nis, rtol=1e-7, equal_nan=True)
        assert (~trajectory.accepted[1:] & valid[b, 1:]).any()  # the gate rejected some updates


def test_the_adaptive_ekf_class_takes_one_update_a_frame():
    from vkfpos_filter import EKF

    f = EKF(noise="adaptive")
    f.initialize(np.eye(4), 0.01 * np.eye(6))
    with pytest.raises(InputError, match="one predict, then at most one update"):
        f.update(np.eye(4), 0.01 * np.eye(6))
    with pytest.raises(InputError, match="noise model"):
        EKF(noise="vb")


def test_a_sequence_whose_only_apr_is_its_last_frame_learns_quietly():
    import warnings

    t, T = handheld_trajectory(60, seed=1)
    p = simulate_predictions(t, T, seed=2)
    only_last = np.zeros(len(p), bool)
    only_last[-1] = True
    q = dataclasses.replace(p, apr_valid=only_last)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" from the robust first step
        filtered, smoothed = filter_sequence(q, noise="adaptive"), smooth_sequence(q, noise="adaptive")
    for trajectory in (filtered, smoothed):
        assert np.isfinite(trajectory.poses).all() and np.isfinite(trajectory.covs).all()
        assert np.allclose(trajectory.poses[-1], se3.from_pose_vector(p.apr_pose[-1]))  # back-filled from it


def test_a_few_frames_learn_nothing_and_take_the_variances_as_given():
    """On 30 frames the variogram cannot tell persistent APR errors from white ones: the factors stay the
    fallback ones, taken as given (the fixed filter's estimates), never the extremes EM alone finds."""
    t, T = handheld_trajectory(30, seed=81)
    p = simulate_predictions(t, T, seed=82, apr_correlation=0.99)
    learned = smooth_sequence(p)
    assert learned.noise.apr == (1.0, 1.0) and learned.noise.rpr == (1.0, 1.0) and learned.noise.identified
    assert np.isnan(learned.noise.apr_correlation).all()
    fixed = smooth_sequence(p, noise="fixed")
    assert np.allclose(learned.poses, fixed.poses, atol=1e-12) and np.allclose(learned.covs, fixed.covs, atol=1e-15)
    longer = smooth_sequence(simulate_predictions(*handheld_trajectory(200, seed=83), seed=84))
    assert np.isfinite(longer.noise.apr_correlation).all()  # with frames enough the variogram runs
