"""The residuals of vkfpos_filter.vision.rgbd_alignment: their Jacobians against finite differences on the right
perturbation U Exp(delta), and the depth residual exact (zero) on a plane at the true motion."""

import numpy as np
import pytest

from vkfpos_filter.lie import se3
from vkfpos_filter.vision.rgbd_alignment import InverseDepth, Tracks, align

K = np.array([[115.2, 0.0, 63.5], [0.0, 115.2, 47.5], [0.0, 0.0, 1.0]])
U_TRUE = se3.exp(np.array([0.012, -0.006, 0.01, 0.004, -0.01, 0.003]))


def _plane_depth(normal, offset, U=None, size=(96, 128)):
    """The z-depth (H, W) seen from the camera at U (relative to frame i) of the plane n . X = d of frame i."""
    U = np.eye(4) if U is None else U
    v, u = np.mgrid[0 : size[0], 0 : size[1]].astype(float)
    b = np.stack((u, v, np.ones_like(u)), axis=-1) @ np.linalg.inv(K).T  # rays of the camera at U
    n, d = U[:3, :3].T @ normal, offset - normal @ U[:3, 3]  # the plane in that camera's frame
    return (d / (b @ n)).astype(np.float32)


@pytest.fixture(scope="module")
def tilted():
    normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    return _plane_depth(normal, 1.2), _plane_depth(normal, 1.2, U_TRUE)


def _numerical(f, U, eps=1e-6):
    return np.stack([(f(U @ se3.exp(eps * e)) - f(U @ se3.exp(-eps * e))) / (2 * eps) for e in np.eye(6)], axis=-1)


def test_the_depth_residual_is_zero_at_the_true_motion_of_a_plane(tilted):
    depth_i, depth_j = tilted
    X = InverseDepth(depth_i).samples(K)
    r, J = InverseDepth(depth_j).residuals(U_TRUE, X, K)
    assert len(r) > 1000 and J.shape == (len(r), 6)
    assert np.max(np.abs(r)) < 1e-5  # 1/m: bilinear interpolation is exact on a plane in inverse depth
    wrong, _ = InverseDepth(depth_j).residuals(U_TRUE @ se3.exp(np.array([0, 0, 0.01, 0, 0, 0])), X, K)
    assert np.median(np.abs(wrong)) > 1e-3


def test_the_depth_jacobian_matches_finite_differences(tilted):
    depth_i, depth_j = tilted
    X = InverseDepth(depth_i).samples(K)[::7]
    target = InverseDepth(depth_j)
    U = U_TRUE @ se3.exp(np.array([0.002, 0.001, -0.002, 0.001, 0.0005, -0.001]))
    r, J = target.residuals(U, X, K)
    numerical = _numerical(lambda V: target.residuals(V, X, K)[0], U)
    assert numerical.shape == J.shape
    np.testing.assert_allclose(J, numerical, atol=2e-3 * np.abs(J).max())


def test_the_track_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    u = rng.uniform([5, 5], [123, 91], (40, 2))
    z = rng.uniform(0.8, 3.0, 40)
    b = np.column_stack((u, np.ones(40))) @ np.linalg.inv(K).T
    X = b * z[:, None]
    Y = (X - U_TRUE[:3, 3]) @ U_TRUE[:3, :3]
    pixels = (Y[:, :2] / Y[:, 2:]) * 115.2 + [63.5, 47.5] + rng.normal(0, 0.2, (40, 2))
    tracks = Tracks(U_TRUE, X, b, z, pixels, K, 1.5e-3)
    assert 0.1 < tracks.pixel_std < 0.4  # the residuals' scale, estimated
    r, J = tracks.residuals(U_TRUE)
    np.testing.assert_allclose(J, _numerical(lambda V: tracks.residuals(V)[0], U_TRUE), rtol=1e-5, atol=1e-6)


def test_align_recovers_the_motion_of_a_plane_from_a_wrong_start(tilted):
    depth_i, depth_j = tilted
    rng = np.random.default_rng(4)
    u = rng.uniform([10, 10], [118, 86], (60, 2))
    z = depth_i[u[:, 1].astype(int), u[:, 0].astype(int)].astype(float)
    b = np.column_stack((u, np.ones(60))) @ np.linalg.inv(K).T
    X = b * z[:, None]
    Y = (X - U_TRUE[:3, 3]) @ U_TRUE[:3, :3]
    pixels = (Y[:, :2] / Y[:, 2:]) * 115.2 + [63.5, 47.5] + rng.normal(0, 0.3, (60, 2))
    start = U_TRUE @ se3.exp(np.array([0.004, -0.003, 0.004, 0.002, 0.002, -0.002]))
    tracks = Tracks(start, X, b, z, pixels, K, 0.0)
    alone, _ = align(start, tracks)
    U, C = align(start, tracks, InverseDepth(depth_j), InverseDepth(depth_i).samples(K))
    e = se3.log(se3.inverse(U_TRUE) @ U)
    assert np.linalg.norm(e[:3]) < 5e-4 and np.all(np.linalg.eigvalsh(C) > 0)
    assert np.linalg.norm(se3.log(se3.inverse(U_TRUE) @ alone)[:3]) > np.linalg.norm(e[:3])  # the tracks alone
