import numpy as np
import pytest
from _helpers import random_rotvec
from scipy.spatial.transform import Rotation

from vkfpos_filter import InputError
from vkfpos_filter.lie import so3


def test_exactly_pi_gives_rotation_vector_of_norm_pi():
    for axis in np.eye(3).tolist() + [[1, 1, 0], [1, -2, 3]]:
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        theta = so3.log(so3.exp(np.pi * axis))
        assert np.linalg.norm(theta) == pytest.approx(np.pi, abs=1e-12)
        assert abs(abs(theta @ axis) - np.pi) < 1e-9
        assert np.allclose(so3.exp(theta), so3.exp(np.pi * axis), atol=1e-12)


def test_two_pi_wraps_to_zero():
    theta = 2 * np.pi * np.array([0.6, 0.0, 0.8])
    assert np.abs(so3.log(so3.exp(theta))).max() < 1e-12


def test_hat_vee():
    theta = np.array([0.1, -2.0, 3.0])
    v = np.array([1.0, 2.0, -0.5])
    assert np.allclose(so3.hat(theta) @ v, np.cross(theta, v))
    assert np.allclose(so3.vee(so3.hat(theta)), theta)
    with pytest.raises(InputError, match="skew"):
        so3.vee(np.eye(3))


@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
def test_quaternions_agree_with_scipy(order):
    rng = np.random.default_rng(4)
    R = Rotation.random(200, random_state=5)
    ours = so3.to_quaternion(R.as_matrix(), order=order)
    theirs = R.as_quat(scalar_first=(order == "wxyz"), canonical=True)
    assert np.allclose(ours, theirs, atol=1e-12)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    xyzw = q if order == "xyzw" else q[:, [1, 2, 3, 0]]
    assert np.allclose(so3.from_quaternion(q, order=order), Rotation.from_quat(xyzw).as_matrix(), atol=1e-12)
    assert np.all(ours[:, 0 if order == "wxyz" else 3] >= 0)


def test_rotation_vectors_agree_with_scipy():
    R = Rotation.random(500, random_state=6)
    assert np.allclose(so3.exp(R.as_rotvec()), R.as_matrix(), atol=1e-12)
    assert np.allclose(so3.log(R.as_matrix()), R.as_rotvec(), atol=1e-10)


def test_quaternion_sign_flip_gives_same_rotation():
    q = np.array([0.3, -0.5, 0.1, 0.8])
    q /= np.linalg.norm(q)
    assert np.allclose(so3.from_quaternion(q, order="wxyz"), so3.from_quaternion(-q, order="wxyz"))


def test_angle_matches_log_norm_and_is_accurate_when_small():
    rng = np.random.default_rng(7)
    theta = np.stack([random_rotvec(rng) for _ in range(100)] + [random_rotvec(rng, 1e-10)])
    assert np.allclose(so3.angle(so3.exp(theta)), np.linalg.norm(theta, axis=-1), rtol=1e-10, atol=1e-15)


def test_project_repairs_and_is_valid_detects():
    rng = np.random.default_rng(8)
    R = so3.exp(random_rotvec(rng))
    M = R + 1e-3 * rng.normal(size=(3, 3))
    assert not so3.is_valid(M)
    assert so3.is_valid(so3.project(M))
    assert np.abs(so3.project(M) - R).max() < 5e-3
    assert not so3.is_valid(-np.eye(3))
    assert so3.is_valid(so3.project(-np.eye(3)))
    assert not so3.is_valid(np.full((3, 3), np.nan))


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2)])
def test_batch_shapes(shape):
    rng = np.random.default_rng(9)
    theta = rng.normal(size=shape + (3,))
    R = so3.exp(theta)
    assert R.shape == shape + (3, 3)
    assert so3.log(R).shape == shape + (3,)
    for f in (so3.right_jacobian, so3.left_jacobian, so3.right_jacobian_inv, so3.left_jacobian_inv, so3.hat):
        assert f(theta).shape == shape + (3, 3)
    assert so3.to_quaternion(R, order="wxyz").shape == shape + (4,)
    assert so3.angle(R).shape == shape
    flat = so3.exp(theta.reshape(-1, 3)).reshape(shape + (3, 3))
    assert np.array_equal(R, flat)


def test_float32_input_gives_float64():
    R = so3.exp(np.array([0.1, 0.2, 0.3], dtype=np.float32))
    assert R.dtype == np.float64


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: so3.exp(np.zeros(4)), r"shape \(\.\.\., 3\)"),
        (lambda: so3.exp([np.nan, 0, 0]), "NaN"),
        (lambda: so3.log(np.ones((3, 3))), "not a rotation"),
        (lambda: so3.log(np.zeros((2, 2))), r"\(\.\.\., 3, 3\)"),
        (lambda: so3.to_quaternion(np.eye(3), order="xyz"), "order"),
        (lambda: so3.from_quaternion([1, 0, 0, 0], order="wxzy"), "order"),
        (lambda: so3.from_quaternion([2, 0, 0, 0], order="wxyz"), "norm"),
        (lambda: so3.from_quaternion([0, 0, 0, 0], order="wxyz"), "norm"),
        (lambda: so3.angle(np.diag([1.0, 1.0, -1.0])), "not a rotation"),
        (lambda: so3.exp("abc"), "numeric"),
    ],
)
def test_bad_input_raises_clear_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()
