"""The compiled kernels run the same equations as the numpy EKF, step for step."""

import numpy as np
import pytest
from _helpers import random_tangent

from vkfpos_filter import _kernels as kernels
from vkfpos_filter import se3
from vkfpos_filter.ekf import EKF, gate_threshold


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.015, 0.025, 1.0, np.pi - 1e-6])
def test_lie_kernels_match_numpy(angle):
    rng = np.random.default_rng(0)
    for _ in range(5):
        tau = random_tangent(rng, angle, scale=2.0)
        T = se3.exp(tau)
        assert np.abs(kernels.se3_exp(tau) - T).max() <= 1e-13
        assert np.abs(kernels.se3_log(T) - se3.log(T)).max() <= 1e-10
        assert np.abs(kernels.se3_inverse(T) - se3.inverse(T)).max() <= 1e-13
        for sign, numpy_jacobian in ((-1.0, se3.right_jacobian), (1.0, se3.left_jacobian)):
            assert np.abs(kernels.se3_jacobian(tau, sign) - numpy_jacobian(tau)).max() <= 1e-12
        for sign, numpy_inverse in ((-1.0, se3.right_jacobian_inv), (1.0, se3.left_jacobian_inv)):
            assert np.abs(kernels.se3_jacobian_inv(tau, sign) - numpy_inverse(tau)).max() <= 1e-9


@pytest.mark.parametrize("iterations, reinit_after", [(1, 3), (3, -1)])
def test_forward_kernel_matches_the_numpy_filter(iterations, reinit_after):
    rng = np.random.default_rng(1)
    N, B = 60, 3
    U = se3.exp(0.05 * rng.normal(size=(N - 1, B, 6)))
    Z = se3.exp(rng.normal(size=(N, B, 6)) * [1, 1, 1, 0.3, 0.3, 0.3])
    Z[::7] = Z[::7] @ se3.exp(np.array([3.0, 0, 0, 0, 0, 0]))  # outliers for the gate and the recovery
    valid = rng.random((N, B)) > 0.2
    valid[0] = True
    Q = np.broadcast_to(0.01 * np.eye(6), (N - 1, B, 6, 6)).copy()
    R = np.broadcast_to(0.2 * np.eye(6), (N, B, 6, 6)).copy()
    F = se3.adjoint(se3.inverse(U))
    threshold = gate_threshold(0.999)
    X, P, nis, accepted, _, _, _ = kernels.ekf_forward(Z, R, valid, U, Q, F, threshold, reinit_after, iterations, False)
    ekf = EKF(reinit_after=None if reinit_after < 0 else reinit_after, iterations=iterations)
    ekf.initialize(Z[0], R[0])
    for k in range(1, N):
        ekf.predict(U[k - 1], Q[k - 1])
        info = ekf.update(Z[k], R[k], valid=valid[k])
        assert np.abs(ekf.pose - X[k]).max() <= 1e-10
        assert np.abs(ekf.cov - P[k]).max() <= 1e-10
        assert np.array_equal(info.accepted, accepted[k])
        assert np.allclose(info.nis, nis[k], equal_nan=True, rtol=1e-9)
    assert not accepted[1:][valid[1:]].all()  # the gate was exercised
