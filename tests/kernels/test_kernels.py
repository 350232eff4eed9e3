"""Every compiled kernel equals its numpy reference: the Lie maps, the conversions, the EKF forward pass
(step by step and under the sequence policy), the RTS smoother and the learned noise's E-step."""

import numpy as np
import pytest
from _helpers import random_tangent

from vkfpos_filter._kernels import ekf as ekf_kernels
from vkfpos_filter._kernels import lie as lie_kernels
from vkfpos_filter._kernels import memory
from vkfpos_filter._kernels import noise as noise_kernels
from vkfpos_filter._kernels import smoother as smoother_kernels
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.filtering.ekf import FixedNoiseEKF
from vkfpos_filter.filtering.forward import forward_pass, gate_threshold
from vkfpos_filter.filtering.smoother import rts_smooth
from vkfpos_filter.lie import se3
from vkfpos_filter.lie.gaussian import pose_vector_covariance, tangent_covariance, variance_scale


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.015, 0.025, 1.0, np.pi - 1e-6])
def test_lie_kernels_match_numpy(angle):
    rng = np.random.default_rng(0)
    for _ in range(5):
        tau = random_tangent(rng, angle, scale=2.0)
        T = se3.exp(tau)
        assert np.abs(lie_kernels.exp(tau) - T).max() <= 1e-13
        assert np.abs(lie_kernels.log(T) - se3.log(T)).max() <= 1e-10
        assert np.abs(lie_kernels.inverse(T) - se3.inverse(T)).max() <= 1e-13
        assert np.abs(lie_kernels.jr(tau) - se3.right_jacobian(tau)).max() <= 1e-12
        assert np.abs(lie_kernels.jl(tau) - se3.left_jacobian(tau)).max() <= 1e-12
        assert np.abs(lie_kernels.jr_inv(tau) - se3.right_jacobian_inv(tau)).max() <= 1e-9
        assert np.abs(lie_kernels.jl_inv(tau) - se3.left_jacobian_inv(tau)).max() <= 1e-9


@pytest.mark.parametrize("iterations, reinit_after", [(1, 3), (3, -1)])
def test_forward_kernel_matches_the_numpy_filter(iterations, reinit_after):
    rng = np.random.default_rng(1)
    N, B = 60, 3
    rpr_pose = 0.05 * rng.normal(size=(N - 1, B, 6))
    rpr_log_var = rng.normal(np.log(0.01), 0.5, size=(N - 1, B, 2))  # per block
    apr_pose = rng.normal(size=(N, B, 6)) * [1, 1, 1, 0.3, 0.3, 0.3]
    apr_pose[::7, :, 0] += 3.0  # outliers for the gate and the recovery
    apr_log_var = rng.normal(np.log(0.2), 0.5, size=(N, B, 6))  # per axis
    apr_var, rpr_var = np.exp(apr_log_var) * [2.0, 2.0, 2.0, 0.5, 0.5, 0.5], np.exp(rpr_log_var) * 3.0
    valid = rng.random((N, B)) > 0.2
    valid[0] = True
    threshold = gate_threshold(0.999)
    inputs = (  # the kernel is batch-major
        np.ascontiguousarray(np.swapaxes(a, 0, 1)) for a in (apr_pose, apr_var, valid, rpr_pose, rpr_var)
    )
    X, P, nis, accepted, _, _, _ = ekf_kernels.ekf_forward(*inputs, threshold, reinit_after, iterations, False, 4)
    Z = se3.from_pose_vector(apr_pose)
    R = tangent_covariance(apr_pose, pose_vector_covariance(apr_log_var, (2.0, 0.5)))
    U, Q = se3.from_pose_vector(rpr_pose), tangent_covariance(rpr_pose, pose_vector_covariance(rpr_log_var, 3.0))
    ekf = FixedNoiseEKF(reinit_after=None if reinit_after < 0 else reinit_after, iterations=iterations)
    ekf.initialize(Z[0], R[0])
    for k in range(1, N):
        ekf.predict(U[k - 1], Q[k - 1])
        info = ekf.update(Z[k], R[k], valid=valid[k])
        assert np.abs(ekf.pose - X[:, k]).max() <= 1e-10
        assert np.abs(ekf.cov - P[:, k]).max() <= 1e-10
        assert np.array_equal(info.accepted, accepted[:, k])
        assert np.allclose(info.nis, nis[:, k], equal_nan=True, rtol=1e-9)
    assert not accepted[:, 1:][valid[1:].T].all()  # the gate was exercised


def test_forward_kernel_is_independent_of_the_batch_split():
    rng = np.random.default_rng(3)
    N, B = 20, 37  # more sequences than blocks, not a multiple of them
    rpr_pose, apr_pose = 0.05 * rng.normal(size=(B, N - 1, 6)), 0.3 * rng.normal(size=(B, N, 6))
    rpr_var, apr_var = np.full((B, N - 1, 2), 0.01), np.full((B, N, 6), 0.2)
    valid = rng.random((B, N)) > 0.3
    valid[:, :3] = False  # frames before the first APR
    valid[:, 3] = True
    together = ekf_kernels.ekf_forward(apr_pose, apr_var, valid, rpr_pose, rpr_var, 20.0, 3, 1, True, 8)
    for b in (0, 17, 36):
        one = ekf_kernels.ekf_forward(
            apr_pose[b : b + 1], apr_var[b : b + 1], valid[b : b + 1], rpr_pose[b : b + 1],
            rpr_var[b : b + 1], 20.0, 3, 1, True, 8,
        )  # fmt: skip
        for a, c in zip(together, one, strict=True):
            assert np.array_equal(a[b : b + 1], c, equal_nan=True)


@pytest.mark.parametrize("angle", [0.0, 0.015, 0.025, 1.0, np.pi - 1e-6])
def test_pose_inputs_match_numpy(angle):
    rng = np.random.default_rng(2)
    N, B = 4, 3
    pose = np.array([[random_tangent(rng, angle, scale=2.0) for _ in range(B)] for _ in range(N)])
    for log_var, scale in ((rng.normal(size=(N, B, 6)), 1.0), (rng.normal(size=(N, B, 2)), (3.0, 0.5))):
        columns = [0, 3] if log_var.shape[-1] == 2 else slice(None)
        T, C = lie_kernels.pose_inputs(pose, np.exp(log_var) * variance_scale(scale)[columns])
        assert np.abs(T - se3.from_pose_vector(pose)).max() <= 1e-13
        assert np.abs(C - tangent_covariance(pose, pose_vector_covariance(log_var, scale))).max() <= 1e-12
    assert np.abs(lie_kernels.adjoint_inverse(T) - se3.adjoint(se3.inverse(T))).max() <= 1e-12


def test_unmanaged_views_share_the_data_and_need_contiguous_arrays():
    a = np.arange(24.0).reshape(2, 3, 4)
    view = memory.unmanaged(a)
    assert view.shape == a.shape and np.array_equal(view, a)
    view[1, 2, 3] = -1.0
    assert a[1, 2, 3] == -1.0  # the same memory, not a copy
    with pytest.raises(ValueError, match="C-contiguous"):
        memory.unmanaged(a[:, ::2])


def _policy_inputs(rng, B, N):
    """Batch-major pose vectors and variances with outliers, missing APRs and late starts."""
    apr_pose = rng.normal(size=(B, N, 6)) * [1, 1, 1, 0.3, 0.3, 0.3]
    apr_pose[:, ::6, 0] += 3.0  # outliers: rejections and re-initializations
    rpr_pose = 0.05 * rng.normal(size=(B, N - 1, 6))
    apr_var = np.exp(rng.normal(np.log(0.2), 0.5, size=(B, N, 6)))
    rpr_var = np.exp(rng.normal(np.log(0.01), 0.5, size=(B, N - 1, 2)))
    valid = rng.random((B, N)) > 0.25
    valid[0, 0] = True
    valid[1, :4] = False  # a sequence that starts late
    valid[1, 4] = True
    return apr_pose, apr_var, valid, rpr_pose, rpr_var


@pytest.mark.parametrize("iterations, reinit_after", [(1, 2), (2, -1)])
def test_forward_kernel_follows_the_sequence_policy_of_the_numpy_driver(iterations, reinit_after):
    rng = np.random.default_rng(4)
    apr_pose, apr_var, valid, rpr_pose, rpr_var = _policy_inputs(rng, 3, 50)
    threshold = gate_threshold(0.99)
    compiled = ekf_kernels.ekf_forward(
        apr_pose, apr_var, valid, rpr_pose, rpr_var, threshold, reinit_after, iterations, True, 2
    )
    Z, R = lie_kernels.pose_inputs(apr_pose, apr_var)
    U, Q = lie_kernels.pose_inputs(rpr_pose, rpr_var)

    def make_filter():
        return FixedNoiseEKF(gate=0.99, reinit_after=None if reinit_after < 0 else reinit_after, iterations=iterations)

    reference = forward_pass(make_filter, Z, R, valid, U, Q)
    assert np.array_equal(compiled[6], reference.start) and reference.start[1] == 4
    for a, b in zip(compiled[:6], reference[:6], strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype == bool:
            assert np.array_equal(a, b)
        else:
            assert np.allclose(a, b, rtol=0.0, atol=1e-10, equal_nan=True)
    assert (~reference.accepted & valid).any()  # the gate rejected some updates


@pytest.mark.parametrize("iterations, reinit_after", [(1, 2), (2, -1)])
def test_tangent_forward_kernel_follows_the_numpy_driver_with_full_covariances(iterations, reinit_after):
    rng = np.random.default_rng(5)
    apr_pose, apr_var, valid, rpr_pose, rpr_var = _policy_inputs(rng, 3, 50)
    Z, R = lie_kernels.pose_inputs(apr_pose, apr_var)
    U, Q = lie_kernels.pose_inputs(rpr_pose, rpr_var)
    mix = np.eye(6) + 0.3 * rng.normal(size=(6, 6))  # correlate every axis with every other
    R, Q = (np.ascontiguousarray(mix @ C @ mix.T) for C in (R, Q))
    threshold = gate_threshold(0.99)
    compiled = ekf_kernels.tangent_forward(Z, R, valid, U, Q, threshold, reinit_after, iterations)

    def make_filter():
        return FixedNoiseEKF(gate=0.99, reinit_after=None if reinit_after < 0 else reinit_after, iterations=iterations)

    reference = forward_pass(make_filter, Z, R, valid, U, Q)
    assert np.array_equal(compiled.start, reference.start) and reference.start[1] == 4
    assert np.array_equal(compiled.accepted, reference.accepted)
    assert (~reference.accepted & valid).any()  # the gate rejected some updates
    for name in ("X", "P", "nis", "X_prior", "P_prior"):
        a, b = getattr(compiled, name), getattr(reference, name)
        assert np.allclose(a, b, rtol=0.0, atol=1e-10, equal_nan=True), name


def test_rts_kernel_matches_the_numpy_smoother():
    rng = np.random.default_rng(5)
    apr_pose, apr_var, valid, rpr_pose, rpr_var = _policy_inputs(rng, 2, 40)
    valid[:] = True
    forward = ekf_kernels.ekf_forward(apr_pose, apr_var, valid, rpr_pose, rpr_var, np.inf, -1, 1, True, 2)
    X, P, _, _, X_prior, P_prior, _ = forward
    U, Q = lie_kernels.pose_inputs(rpr_pose, rpr_var)
    first = np.broadcast_to(np.eye(6), (2, 1, 6, 6))
    F = np.concatenate((first, lie_kernels.adjoint_inverse(U)), axis=1)
    Q = np.concatenate((first, Q), axis=1)
    Xs, Ps = rts_smooth(X, P, X_prior, P_prior, F, Q)
    Xc, Pc = smoother_kernels.rts_smooth(X, P, X_prior, P_prior, F, Q)
    assert np.abs(Xc - Xs).max() <= 1e-10
    assert np.abs(Pc - Ps).max() <= 1e-10
    assert np.abs(Xs - X).max() > 1e-3  # smoothing moved the poses


def test_the_e_step_kernels_match_the_numpy_e_step():
    from vkfpos_filter.noise import residuals

    rng = np.random.default_rng(8)
    apr_pose, apr_var, valid, rpr_pose, rpr_var = _policy_inputs(rng, 3, 60)
    Z, R = lie_kernels.pose_inputs(apr_pose, apr_var)
    U, Q = lie_kernels.pose_inputs(rpr_pose, rpr_var)
    threshold = gate_threshold(0.99)
    passed = ekf_kernels.tangent_forward(Z, R, valid, U, Q, threshold, 2, 1)
    first = np.broadcast_to(np.eye(6), (3, 1, 6, 6))
    F = np.concatenate((first, lie_kernels.adjoint_inverse(U)), axis=1)
    Xs, Ps = rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, np.concatenate((first, Q), axis=1))
    smoothed = (passed.X, Xs, Ps, passed.X_prior, passed.P, passed.P_prior, F)
    C = residuals.cross_covariances(*smoothed)
    assert np.abs(noise_kernels.cross_covariances(*smoothed) - C).max() <= 1e-10 * np.abs(C).max()
    for ours, theirs in zip(noise_kernels.residual_ratios(Z, R, U, Q, Xs, Ps, C),
                            residuals.residual_ratios(Z, R, U, Q, Xs, Ps, C), strict=True):  # fmt: skip
        assert ours.shape == theirs.shape and np.abs(ours - theirs).max() <= 1e-10 * np.abs(theirs).max()
    assert np.isnan(passed.nis).any() and (~passed.accepted & valid).any()  # frames without and rejected
    for gate in (threshold, np.inf):
        ours, theirs = noise_kernels.log_likelihood(passed, Z, R, gate), residuals.log_likelihood(passed, Z, R, gate)
        assert abs(ours - theirs) <= 1e-10 * abs(theirs)


def test_the_fixed_lag_window_kernel_matches_the_numpy_smoother_over_each_window():
    rng = np.random.default_rng(6)
    apr_pose, apr_var, valid, rpr_pose, rpr_var = (a[:1] for a in _policy_inputs(rng, 2, 30))
    valid[:] = True
    X, P, _, _, X_prior, P_prior, _ = ekf_kernels.ekf_forward(
        apr_pose, apr_var, valid, rpr_pose, rpr_var, np.inf, -1, 1, True, 1
    )
    U, Q = lie_kernels.pose_inputs(rpr_pose, rpr_var)
    first = np.broadcast_to(np.eye(6), (1, 1, 6, 6))
    F = np.concatenate((first, lie_kernels.adjoint_inverse(U)), axis=1)[0]
    Q = np.concatenate((first, Q), axis=1)[0]
    lag = 7
    C = lag + 1
    rings = [np.zeros((2 * C, n, n)) for n in (4, 6, 4, 6, 6, 6, 4, 6)]  # X, P, X-, P-, F, Q, (X-)^-1, G
    Xs, Ps = np.empty((C, 4, 4)), np.empty((C, 6, 6))
    for k in range(X.shape[1]):
        for ring, frames in zip(rings, (X[0], P[0], X_prior[0], P_prior[0], F, Q), strict=False):
            ring[k % C] = frames[k]
        smoother_kernels.window_into(*rings, k, lag, Xs, Ps)
        if k >= lag:
            window = slice(k - lag, k + 1)
            expected = rts_smooth(X[0, window], P[0, window], X_prior[0, window], P_prior[0, window], F[window],
                                  Q[window])  # fmt: skip
            assert np.abs(Xs - expected[0]).max() <= 1e-10 and np.abs(Ps - expected[1]).max() <= 1e-10


@pytest.mark.parametrize(
    "rotation, log_var, std",
    [("logq", "block", (2.0, 2.0, 2.0)), ("rotvec", "block", (1.0, 2.0, 4.0)), ("rotvec", "axis", (0.5, 0.5, 0.5))],
)
def test_the_row_decoder_equals_decode_outputs_bit_for_bit(rotation, log_var, std):
    from vkfpos_filter.errors import ModelError
    from vkfpos_filter.networks.contract import ModelSpec
    from vkfpos_filter.networks.preprocessing import Decoder

    spec = ModelSpec(role="rpr_head", rotation=rotation, log_var=log_var, translation_mean=np.array([1.0, -2.0, 0.5]),
                     translation_std=np.array(std))  # fmt: skip
    decoder = Decoder(spec)
    rng = np.random.default_rng(7)
    width = 2 if log_var == "block" else 6
    for _ in range(20):
        raw_pose = rng.normal(size=(1, 6)).astype(np.float32)
        raw_log_var = rng.normal(0.0, 12.0, size=(1, width)).astype(np.float32)  # some outside the range
        pose, decoded = decoder.row(raw_pose[0], raw_log_var[0], "model.onnx")
        expected_pose, expected_log_var = decoder(raw_pose, raw_log_var)
        assert np.array_equal(pose, expected_pose[0]) and np.array_equal(decoded, expected_log_var[0])
    raw_log_var[0, -1] = np.nan
    with pytest.raises(ModelError, match="model.onnx: output 'log_var' is NaN or inf"):
        decoder.row(raw_pose[0], raw_log_var[0], "model.onnx")


def test_a_nan_nis_is_rejected_not_applied():
    """Variances of 1e-13 and 1e13 in one covariance make S numerically indefinite and its NIS NaN; the
    gate must reject such an update rather than let NaN into the state (it used to, on 298 of 300
    frames; the predictions file now bounds log-variances well inside such values)."""
    t, T = handheld_trajectory(300, seed=13)
    p = simulate_predictions(t, T, seed=14)
    apr_var = np.tile(np.exp([-30.0, 30.0]), (1, 300, 1))
    rpr_var = np.ascontiguousarray(np.exp(p.rpr_log_var)[None])
    apr_pose, rpr_pose = np.ascontiguousarray(p.apr_pose[None]), np.ascontiguousarray(p.rpr_pose[None])
    valid = np.ones((1, 300), bool)
    X, P, nis, accepted, *_ = ekf_kernels.ekf_forward(
        apr_pose, apr_var, valid, rpr_pose, rpr_var, 22.46, 10, 1, False, 2
    )  # fmt: skip
    assert np.isnan(nis[0, 1:]).sum() > 10  # the case arises
    assert np.isfinite(X).all() and np.isfinite(P).all()
    assert not accepted[0, 1:][np.isnan(nis[0, 1:])].any()
