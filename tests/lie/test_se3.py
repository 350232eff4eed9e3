import numpy as np
import pytest
from _helpers import numerical_jacobian, random_rotvec, random_tangent, relative_error
from scipy.spatial.transform import Rotation

from vkfpos_filter import InputError
from vkfpos_filter.lie import se3, so3

KNOWN_EXP = np.array(
    [
        [0.9357548033, -0.2831649606, 0.2101917060, 0.3812020922],
        [0.3029327134, 0.9505806179, -0.0680313164, 0.5286586060],
        [-0.1805400767, 0.1273345749, 0.9752903090, 0.5871602319],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def test_exp_known_value():
    T = se3.exp([0.4, 0.5, 0.6, 0.1, 0.2, 0.3])
    assert np.abs(T - KNOWN_EXP).max() < 1e-10


def test_exactly_pi_and_two_pi():
    rho = np.array([0.3, -0.2, 1.0])
    T = se3.exp(np.concatenate((rho, [0.0, 0.0, np.pi])))
    tau = se3.log(T)
    assert np.linalg.norm(tau[3:]) == pytest.approx(np.pi, abs=1e-12)
    assert np.allclose(se3.exp(tau), T, atol=1e-12)
    T = se3.exp(np.concatenate((rho, [0.0, 2 * np.pi, 0.0])))
    assert np.abs(se3.log(T)[3:]).max() < 1e-12


def _check_jacobians(tau, eps_inv):
    X = se3.exp(tau)
    X_inv = se3.inverse(X)
    zero = np.zeros(6)
    Jr = numerical_jacobian(lambda d: se3.log(X_inv @ se3.exp(tau + d)), zero)
    Jl = numerical_jacobian(lambda d: se3.log(se3.exp(tau + d) @ X_inv), zero)
    Jr_inv = numerical_jacobian(lambda d: se3.log(X @ se3.exp(d)), zero, eps=eps_inv)
    Jl_inv = numerical_jacobian(lambda d: se3.log(se3.exp(d) @ X), zero, eps=eps_inv)
    assert relative_error(se3.right_jacobian(tau), Jr) <= 1e-7
    assert relative_error(se3.left_jacobian(tau), Jl) <= 1e-7
    assert relative_error(se3.right_jacobian_inv(tau), Jr_inv) <= 1e-7
    assert relative_error(se3.left_jacobian_inv(tau), Jl_inv) <= 1e-7


def test_adjoint_against_definition_and_finite_differences():
    rng = np.random.default_rng(13)
    T = se3.exp(random_tangent(rng))
    tau = random_tangent(rng, 0.5)
    assert np.allclose(T @ se3.exp(tau) @ se3.inverse(T), se3.exp(se3.adjoint(T) @ tau), atol=1e-12)
    T_inv = se3.inverse(T)
    J = numerical_jacobian(lambda d: se3.log(T @ se3.exp(d) @ T_inv), np.zeros(6))
    assert relative_error(se3.adjoint(T), J) <= 1e-7
    assert np.allclose(se3.adjoint(T_inv), np.linalg.inv(se3.adjoint(T)), atol=1e-12)


def test_group_operations():
    rng = np.random.default_rng(14)
    X, Y = se3.exp(random_tangent(rng)), se3.exp(random_tangent(rng))
    assert np.allclose(se3.compose(X, se3.inverse(X)), np.eye(4), atol=1e-12)
    tau = random_tangent(rng, 1.0)
    assert np.allclose(se3.minus(se3.plus(X, tau), X), tau, atol=1e-12)
    assert np.allclose(se3.plus(X, se3.minus(Y, X)), Y, atol=1e-12)
    p = rng.normal(size=(5, 3))
    assert np.allclose(se3.act(X, p), p @ X[:3, :3].T + X[:3, 3])
    assert np.allclose(se3.act(se3.compose(X, Y), p), se3.act(X, se3.act(Y, p)))


def test_pose_vector_round_trip_and_distinct_from_log():
    p = np.array([1.0, -2.0, 0.5, 0.4, -0.3, 1.2])
    T = se3.from_pose_vector(p)
    assert np.allclose(T[:3, 3], p[:3])
    assert np.allclose(T[:3, :3], Rotation.from_rotvec(p[3:]).as_matrix(), atol=1e-14)
    assert np.allclose(se3.to_pose_vector(T), p, atol=1e-12)
    assert not np.allclose(se3.log(T)[:3], p[:3], atol=1e-3)
    assert np.allclose(se3.log(T)[3:], p[3:], atol=1e-12)


@pytest.mark.parametrize("angle", [1e-8, 0.5, 2.0, np.pi - 1e-6])
def test_pose_vector_jacobian_against_finite_differences(angle):
    rng = np.random.default_rng(15)
    p = np.concatenate((rng.normal(size=3), random_rotvec(rng, angle)))
    T_inv = se3.inverse(se3.from_pose_vector(p))
    G = numerical_jacobian(lambda n: se3.log(T_inv @ se3.from_pose_vector(p + n)), np.zeros(6))
    assert relative_error(se3.pose_vector_to_tangent_jacobian(p), G) <= 1e-7
    assert np.allclose(
        se3.tangent_to_pose_vector_jacobian(p) @ se3.pose_vector_to_tangent_jacobian(p), np.eye(6), atol=1e-12
    )


def test_pose_vector_covariance_to_tangent_by_monte_carlo():
    rng = np.random.default_rng(16)
    p = np.array([0.5, 1.0, -0.2, 0.9, -1.4, 0.6])  # |phi| ~ 1.8 rad: Jr far from I
    sigma = np.array([0.02, 0.05, 0.03, 0.01, 0.03, 0.02])
    L = np.diag(sigma) @ np.linalg.cholesky(
        np.array(
            [
                [1, 0.3, 0, 0, 0, 0.1],
                [0.3, 1, 0, 0, 0, 0],
                [0, 0, 1, 0.2, 0, 0],
                [0, 0, 0.2, 1, 0, 0],
                [0, 0, 0, 0, 1, 0],
                [0.1, 0, 0, 0, 0, 1],
            ]
        )
    )
    Sigma_p = L @ L.T
    samples = p + rng.standard_normal((200_000, 6)) @ L.T
    T_inv = se3.inverse(se3.from_pose_vector(p))
    tangents = se3.log(T_inv @ se3.from_pose_vector(samples))
    empirical = np.cov(tangents.T)
    G = se3.pose_vector_to_tangent_jacobian(p)
    predicted = G @ Sigma_p @ G.T
    naive = Sigma_p
    error = np.linalg.norm(empirical - predicted) / np.linalg.norm(predicted)
    assert error < 0.02
    assert np.linalg.norm(empirical - naive) / np.linalg.norm(predicted) > 5 * error


def test_quaternion_poses():
    rng = np.random.default_rng(17)
    T = se3.exp(random_tangent(rng))
    t, q = se3.to_quaternion(T, order="xyzw")
    assert np.allclose(se3.from_quaternion(t, q, order="xyzw"), T, atol=1e-12)
    t, q = se3.to_quaternion(T, order="wxyz")
    assert np.allclose(se3.from_quaternion(t, q, order="wxyz"), T, atol=1e-12)


def test_interpolate_endpoints_and_midpoint():
    rng = np.random.default_rng(18)
    X, Y = se3.exp(random_tangent(rng)), se3.exp(random_tangent(rng))
    assert np.allclose(se3.interpolate(X, Y, 0.0), X, atol=1e-12)
    assert np.allclose(se3.interpolate(X, Y, 1.0), Y, atol=1e-12)
    M = se3.interpolate(X, Y, 0.5)
    assert np.allclose(se3.minus(M, X), se3.minus(Y, M), atol=1e-10)
    assert se3.interpolate(np.stack([X, Y]), np.stack([Y, X]), np.array([0.25, 0.5])).shape == (2, 4, 4)


def test_mean_recovers_centre_of_symmetric_set():
    rng = np.random.default_rng(19)
    C = se3.exp(random_tangent(rng))
    d = 0.3 * rng.normal(size=(10, 6))
    Xs = np.concatenate((C @ se3.exp(d), C @ se3.exp(-d)))
    assert np.allclose(se3.mean(Xs), C, atol=1e-9)
    # weights: all weight on one pose returns it
    w = np.zeros(20)
    w[3] = 1.0
    assert np.allclose(se3.mean(Xs, w), Xs[3], atol=1e-10)
    with pytest.raises(InputError, match="weights"):
        se3.mean(Xs, -w)


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2)])
def test_batch_shapes_and_broadcasting(shape):
    rng = np.random.default_rng(20)
    tau = rng.normal(size=shape + (6,))
    T = se3.exp(tau)
    assert T.shape == shape + (4, 4)
    assert se3.log(T).shape == shape + (6,)
    for f in (se3.right_jacobian, se3.left_jacobian, se3.right_jacobian_inv, se3.left_jacobian_inv):
        assert f(tau).shape == shape + (6, 6)
    assert se3.adjoint(T).shape == shape + (6, 6)
    assert se3.to_pose_vector(T).shape == shape + (6,)
    assert np.array_equal(se3.exp(tau.reshape(-1, 6)).reshape(T.shape), T)
    # one pose broadcast against a batch
    X = se3.exp(rng.normal(size=6))
    assert se3.compose(X, T).shape == shape + (4, 4)
    assert se3.act(T, np.zeros(3)).shape == shape + (3,)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: se3.exp(np.zeros(3)), r"shape \(\.\.\., 6\)"),
        (lambda: se3.exp([0, 0, 0, np.inf, 0, 0]), "NaN or inf"),
        (lambda: se3.log(np.ones((4, 4))), "not a rigid transform"),
        (lambda: se3.log(np.diag([1.0, 1.0, 1.0, 2.0])), "not a rigid transform"),
        (lambda: se3.inverse(np.eye(3)), r"\(\.\.\., 4, 4\)"),
        (lambda: se3.to_quaternion(np.eye(4), order="ijkw"), "order"),
        (lambda: se3.from_rotation_translation(2 * np.eye(3), np.zeros(3)), "project"),
    ],
)
def test_bad_input_raises_clear_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_rotation_error_matches_quaternion_formula():
    rng = np.random.default_rng(21)
    R1 = so3.exp(random_rotvec(rng))
    R2 = so3.exp(random_rotvec(rng))
    q1 = so3.to_quaternion(R1, order="wxyz")
    q2 = so3.to_quaternion(R2, order="wxyz")
    assert so3.angle(R1.T @ R2) == pytest.approx(2 * np.arccos(min(1.0, abs(q1 @ q2))), abs=1e-10)


def test_network_covariance_round_trip():
    from vkfpos_filter.lie.gaussian import (
        pose_vector_covariance,
        pose_vector_covariance_from_tangent,
        tangent_covariance,
    )

    p = np.array([0.5, 1.0, -0.2, 0.9, -1.4, 0.6])
    Sigma_p = pose_vector_covariance(np.array([-3.0, -6.0]), scale=(2.0, 0.5))
    assert np.allclose(np.diag(Sigma_p), [2 * np.exp(-3.0)] * 3 + [0.5 * np.exp(-6.0)] * 3)
    C = tangent_covariance(p, Sigma_p)
    assert np.allclose(C[:3, :3], Sigma_p[:3, :3])  # isotropic translation block: R^T s^2 I R = s^2 I
    assert not np.allclose(C[3:, 3:], Sigma_p[3:, 3:], rtol=1e-2)  # the rotation block is not unchanged
    assert np.allclose(pose_vector_covariance_from_tangent(p, C), Sigma_p, atol=1e-15)
