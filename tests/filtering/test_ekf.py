"""The SE(3) EKF: exact Jacobians, equivalent forms, gating, recovery, batching, stability."""

import numpy as np
import pytest
from _helpers import numerical_jacobian, random_tangent, relative_error

from vkfpos_filter import InputError
from vkfpos_filter.filtering.ekf import FixedNoiseEKF, predict, update
from vkfpos_filter.filtering.forward import gate_threshold
from vkfpos_filter.lie import se3


def _random_covariance(rng, scale=0.1):
    A = scale * rng.normal(size=(6, 6))
    return A @ A.T + scale**2 * np.eye(6)


def test_prediction_jacobian_is_adjoint_of_inverse_control():
    rng = np.random.default_rng(0)
    X, U = se3.exp(random_tangent(rng)), se3.exp(random_tangent(rng, 1.0))
    X_prior = X @ U
    F = numerical_jacobian(lambda d: se3.log(se3.inverse(X_prior) @ X @ se3.exp(d) @ U), np.zeros(6))
    assert relative_error(se3.adjoint(se3.inverse(U)), F) <= 1e-7
    P, Q = _random_covariance(rng), _random_covariance(rng)
    X1, P1 = predict(X, P, U, Q)
    assert np.allclose(X1, X_prior)
    assert np.allclose(P1, F @ P @ F.T + Q, atol=1e-9)


@pytest.mark.parametrize("residual_angle", [1e-6, 0.3, 1.5])
def test_measurement_jacobian_is_exact(residual_angle):
    rng = np.random.default_rng(1)
    X = se3.exp(random_tangent(rng))
    Z = X @ se3.exp(random_tangent(rng, residual_angle, scale=0.5))
    Z_inv = se3.inverse(Z)
    r = se3.minus(Z, X)
    # H = d/d(delta) Log(Z^-1 X Exp(delta)) at 0 = Jl^-1(r)
    H = numerical_jacobian(lambda d: se3.log(Z_inv @ X @ se3.exp(d)), np.zeros(6))
    assert relative_error(se3.left_jacobian_inv(r), H) <= 1e-7
    # noise X_true = Z Exp(v): d/dv Log(Z^-1 Z Exp(v)) = I, the noise enters unchanged
    M = numerical_jacobian(lambda v: se3.log(Z_inv @ Z @ se3.exp(v)), np.zeros(6))
    assert np.allclose(M, np.eye(6), atol=1e-8)
    # equivalent chart-of-X^- form: r = delta + Jl(r) v, with H = I and M = Jl(r)
    M_prior = numerical_jacobian(lambda v: se3.log(se3.inverse(X) @ Z @ se3.exp(v)), np.zeros(6))
    assert relative_error(se3.right_jacobian_inv(r), M_prior) <= 1e-7
    assert np.allclose(se3.left_jacobian(r) @ r, r, atol=1e-12)


@pytest.mark.parametrize("residual_angle", [1e-6, 0.3, 1.5])
def test_update_equals_the_equivalent_form_with_mapped_noise(residual_angle):
    rng = np.random.default_rng(2)
    X = se3.exp(random_tangent(rng))
    Z = X @ se3.exp(random_tangent(rng, residual_angle, scale=0.5))
    P, R = _random_covariance(rng, 0.3), _random_covariance(rng, 0.2)
    X1, P1, info = update(X, P, Z, R, gate=None)
    r = se3.minus(Z, X)
    M = se3.left_jacobian(r)
    S = P + M @ R @ M.T  # H = I
    K = P @ np.linalg.inv(S)
    delta = K @ r
    assert np.allclose(X1, X @ se3.exp(delta), atol=1e-12)
    assert info.nis == pytest.approx(r @ np.linalg.solve(S, r), rel=1e-9)
    IK = np.eye(6) - K
    P_plus = IK @ P @ IK.T + K @ M @ R @ M.T @ K.T
    J = se3.right_jacobian(delta)
    assert np.allclose(P1, J @ P_plus @ J.T, atol=1e-10)


def test_small_residual_reduces_to_textbook_update():
    rng = np.random.default_rng(3)
    X = se3.exp(random_tangent(rng))
    Z = X @ se3.exp(1e-9 * rng.normal(size=6))
    P, R = _random_covariance(rng), _random_covariance(rng)
    _, P1, _ = update(X, P, Z, R, gate=None)
    K = P @ np.linalg.inv(P + R)
    assert np.allclose(P1, (np.eye(6) - K) @ P, atol=1e-9)


def test_iterated_update_converges_to_map_of_one_step():
    """With a huge prior the IEKF lands on Z with covariance R exactly; one EKF step does not."""
    rng = np.random.default_rng(4)
    X = se3.exp(random_tangent(rng))
    Z = X @ se3.exp(random_tangent(rng, 1.2, scale=1.0))
    R = _random_covariance(rng, 0.05)
    P = 1e8 * np.eye(6)
    Xi, Pi, _ = update(X, P, Z, R, gate=None, iterations=20)
    assert np.allclose(Xi, Z, atol=1e-6)
    assert np.allclose(Pi, R, rtol=1e-4, atol=1e-8)
    X1, P1, _ = update(X, P, Z, R, gate=None, iterations=1)
    assert np.allclose(X1, Z, atol=1e-6)  # Jl(r) r = r: the mean is right
    assert not np.allclose(P1, R, rtol=1e-2)  # but the covariance is linearized at the prior


def test_iterated_update_minimizes_the_posterior_cost():
    rng = np.random.default_rng(5)
    X = se3.exp(random_tangent(rng))
    Z = X @ se3.exp(random_tangent(rng, 0.8, scale=0.5))
    P, R = _random_covariance(rng, 0.4), _random_covariance(rng, 0.4)
    Xi, _, _ = update(X, P, Z, R, gate=None, iterations=30)
    P_inv, R_inv = np.linalg.inv(P), np.linalg.inv(R)

    def cost(d):
        e = se3.log(se3.inverse(Z) @ X @ se3.exp(d))
        return d @ P_inv @ d + e @ R_inv @ e

    d_star = se3.minus(Xi, X)
    gradient = numerical_jacobian(lambda d: np.atleast_1d(cost(d)), d_star)[0]
    assert np.linalg.norm(gradient) < 1e-6 * max(1.0, np.linalg.norm(P_inv))


def test_gate_rejects_far_measurement_and_keeps_state():
    rng = np.random.default_rng(6)
    X, P, R = np.eye(4), 0.01 * np.eye(6), 0.01 * np.eye(6)
    Z_far = se3.exp(np.array([3.0, 0, 0, 0, 0, 0]))
    X1, P1, info = update(X, P, Z_far, R)
    assert not info.accepted and info.nis > gate_threshold(0.999)
    assert np.array_equal(X1, X) and np.array_equal(P1, P)
    X2, _, info = update(X, P, Z_far, R, gate=None)
    assert info.accepted and X2[0, 3] > 1.0
    del rng


def test_gate_threshold_values():
    assert gate_threshold(0.999) == pytest.approx(22.4577, abs=1e-3)
    assert gate_threshold(None) == np.inf
    with pytest.raises(InputError, match="gate probability"):
        gate_threshold(1.5)


def test_reinitializes_after_consecutive_rejections():
    ekf = FixedNoiseEKF(reinit_after=3)
    ekf.initialize(np.eye(4), 1e-4 * np.eye(6))
    Z = se3.exp(np.array([5.0, 0, 0, 0, 0, 0]))
    flags = []
    for _ in range(3):
        ekf.predict(np.eye(4), 1e-6 * np.eye(6))
        info = ekf.update(Z, 1e-4 * np.eye(6))
        flags.append((bool(info.accepted), bool(info.reinitialized)))
    assert flags == [(False, False), (False, False), (False, True)]
    assert np.allclose(ekf.pose, Z) and np.allclose(ekf.cov, 1e-4 * np.eye(6))


def test_missing_measurement_is_prediction_only():
    ekf = FixedNoiseEKF()
    ekf.initialize(np.eye(4), 0.01 * np.eye(6))
    ekf.predict(se3.exp(np.array([0.1, 0, 0, 0, 0, 0.1])), 0.001 * np.eye(6))
    pose, cov = ekf.pose.copy(), ekf.cov.copy()
    info = ekf.update(np.full((4, 4), np.nan), np.full((6, 6), np.nan), valid=False)
    assert not info.accepted and np.isnan(info.nis)
    assert np.array_equal(ekf.pose, pose) and np.array_equal(ekf.cov, cov)


def test_batched_filter_equals_single_runs():
    rng = np.random.default_rng(7)
    B, steps = 5, 30
    Z0 = se3.exp(rng.normal(size=(B, 6)))
    Us = se3.exp(0.1 * rng.normal(size=(steps, B, 6)))
    Zs = se3.exp(rng.normal(size=(steps, B, 6)))
    valid = rng.random((steps, B)) > 0.2
    Q, R = 0.01 * np.eye(6), 0.5 * np.eye(6)
    batched = FixedNoiseEKF(iterations=2)
    batched.initialize(Z0, R)
    poses, infos = [], []
    for k in range(steps):
        batched.predict(Us[k], Q)
        infos.append(batched.update(Zs[k], R, valid=valid[k]))
        poses.append((batched.pose.copy(), batched.cov.copy()))
    for b in range(B):
        single = FixedNoiseEKF(iterations=2)
        single.initialize(Z0[b], R)
        for k in range(steps):
            single.predict(Us[k, b], Q)
            info = single.update(Zs[k, b], R, valid=valid[k, b])
            assert np.abs(single.pose - poses[k][0][b]).max() <= 1e-12
            assert np.abs(single.cov - poses[k][1][b]).max() <= 1e-12
            assert bool(info.accepted) == bool(infos[k].accepted[b])
    assert any(not info.accepted.all() for info in infos)  # the gate and missing frames were exercised


@pytest.mark.parametrize("apr_var, rpr_var", [(1e-10, 1e4), (1e4, 1e-10), (1e-12, 1e-12), (1e6, 1e6)])
def test_covariance_stays_symmetric_positive_definite(apr_var, rpr_var):
    rng = np.random.default_rng(8)
    steps, B = 100_000, 1
    ekf = FixedNoiseEKF(gate=None)
    ekf.initialize(np.eye(4), apr_var * np.eye(6))
    Q = rpr_var * np.diag([1.0, 2.0, 3.0, 0.5, 0.1, 1.0])
    R = apr_var * np.diag([1.0, 1.0, 1.0, 0.01, 0.01, 0.01])
    # run the 1e5 steps as a batch of parallel chains to keep the test fast
    chains = 200
    ekf.initialize(np.broadcast_to(np.eye(4), (chains, 4, 4)), apr_var * np.eye(6))
    U = se3.exp(0.05 * rng.normal(size=(steps // chains, chains, 6)))
    Z = se3.exp(0.05 * rng.normal(size=(steps // chains, chains, 6)))
    for k in range(steps // chains):
        ekf.predict(U[k], Q)
        ekf.update(Z[k], R)
        assert np.all(np.isfinite(ekf.cov))
    P = ekf.cov
    assert np.abs(P - np.swapaxes(P, -1, -2)).max() <= 1e-12 * np.abs(P).max()
    assert np.all(np.linalg.eigvalsh(P) > 0)
    del B


def test_bad_inputs_are_named():
    ekf = FixedNoiseEKF()
    with pytest.raises(InputError, match="not initialized"):
        ekf.predict(np.eye(4), np.eye(6))
    ekf.initialize(np.eye(4), np.eye(6))
    with pytest.raises(InputError, match="`cov` must be positive definite"):
        ekf.predict(np.eye(4), -np.eye(6))
    with pytest.raises(InputError, match="`U` is not a rigid transform"):
        ekf.predict(2 * np.eye(4), np.eye(6))
    with pytest.raises(InputError, match="`iterations`"):
        FixedNoiseEKF(iterations=0)
    with pytest.raises(InputError, match="symmetric"):
        update(np.eye(4), np.eye(6), np.eye(4), np.triu(np.ones((6, 6))) + 5 * np.eye(6))


def test_update_info_residual_is_prior_chart_residual():
    X = np.eye(4)
    Z = se3.exp(np.array([0.1, 0.2, 0.3, 0.01, 0.02, 0.03]))
    _, _, info = update(X, np.eye(6), Z, np.eye(6), gate=None)
    assert np.allclose(info.residual, se3.log(Z)) and info.accepted and info.nis > 0
