"""Properties every Lie group of the library must have, checked the same way on SO(3) and SE(3).

Hypothesis draws tangents with angles near 0, on both sides of the small-angle switch of the series,
near pi and anywhere between, and checks the round trips, each Jacobian against finite differences on
the group (``Exp(tau + d) ~ Exp(tau) Exp(Jr d)`` and its three siblings), the identities between
them, and that batch shapes come out as they went in.
"""

from dataclasses import dataclass

import numpy as np
import pytest
from _helpers import numerical_jacobian
from hypothesis import given, settings
from hypothesis import strategies as st

from vkfpos_filter.lie import se3, so3
from vkfpos_filter.lie.so3 import SMALL_ANGLE


@dataclass(frozen=True)
class Group:
    name: str
    module: object
    dim: int

    def tangent(self, rho, theta):
        return np.asarray(theta) if self.dim == 3 else np.concatenate((rho, theta))

    def inverse(self, X):
        return np.swapaxes(X, -1, -2) if self.dim == 3 else se3.inverse(X)

    def adjoint(self, X):
        return X if self.dim == 3 else se3.adjoint(X)


GROUPS = [Group("SO3", so3, 3), Group("SE3", se3, 6)]
SPECIAL_ANGLES = [0.0, 1e-12, 1e-8, SMALL_ANGLE * (1 - 1e-6), SMALL_ANGLE * (1 + 1e-6), 0.5, np.pi - 1e-3]

unit = st.floats(-1, 1, allow_nan=False)
axes = st.tuples(unit, unit, unit).filter(lambda v: np.linalg.norm(v) > 1e-3)
angles = st.one_of(st.sampled_from(SPECIAL_ANGLES), st.floats(0, np.pi - 1e-3))
rhos = st.tuples(*(st.floats(-3, 3, allow_nan=False),) * 3)


def _tangent(group, rho, axis, angle):
    return group.tangent(rho, np.asarray(axis) / np.linalg.norm(axis) * angle)


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
@given(rho=rhos, axis=axes, angle=st.one_of(angles, st.floats(np.pi - 1e-3, np.pi - 1e-9)))
@settings(max_examples=150, deadline=None)
def test_log_and_exp_invert_each_other(group, rho, axis, angle):
    tau = _tangent(group, rho, axis, angle)
    X = group.module.exp(tau)
    tol = (1e-12 if angle < 3.0 else 1e-9) * max(1.0, np.linalg.norm(rho))
    assert np.abs(group.module.log(X) - tau).max() <= tol
    assert np.abs(group.module.exp(group.module.log(X)) - X).max() <= 1e-12 * max(1.0, np.linalg.norm(rho))


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
@given(rho=rhos, axis=axes, angle=angles)
@settings(max_examples=60, deadline=None)
def test_jacobians_against_finite_differences_on_the_group(group, rho, axis, angle):
    g = group.module
    tau = _tangent(group, rho, axis, angle)
    X, X_inv = g.exp(tau), group.inverse(g.exp(tau))
    cases = {
        "right_jacobian": lambda d: g.log(X_inv @ g.exp(tau + d)),  # Exp(tau + d) = Exp(tau) Exp(Jr d)
        "left_jacobian": lambda d: g.log(g.exp(tau + d) @ X_inv),  # Exp(tau + d) = Exp(Jl d) Exp(tau)
        "right_jacobian_inv": lambda d: g.log(X @ g.exp(d)),  # Log(Exp(tau) Exp(d)) = tau + Jr^-1 d
        "left_jacobian_inv": lambda d: g.log(g.exp(d) @ X),  # Log(Exp(d) Exp(tau)) = tau + Jl^-1 d
    }
    scale = max(1.0, np.linalg.norm(rho))
    for name, f in cases.items():
        numeric = numerical_jacobian(f, np.zeros(group.dim))
        assert np.abs(getattr(g, name)(tau) - numeric).max() <= 1e-6 * scale, name


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
@given(rho=rhos, axis=axes, angle=angles)
@settings(max_examples=100, deadline=None)
def test_jacobian_identities(group, rho, axis, angle):
    g = group.module
    tau = _tangent(group, rho, axis, angle)
    eye = np.eye(group.dim)
    scale = max(1.0, np.linalg.norm(rho)) ** 2
    assert np.allclose(g.right_jacobian(tau) @ g.right_jacobian_inv(tau), eye, atol=1e-10 * scale)
    assert np.allclose(g.left_jacobian(tau) @ g.left_jacobian_inv(tau), eye, atol=1e-10 * scale)
    assert np.allclose(g.left_jacobian(tau), g.right_jacobian(-tau), atol=1e-12 * scale)
    Ad = group.adjoint(g.exp(tau))
    assert np.allclose(g.left_jacobian(tau), Ad @ g.right_jacobian(tau), atol=1e-10 * scale)  # Jl = Ad(X) Jr
    assert np.allclose(g.right_jacobian(tau) @ tau, tau, atol=1e-12 * scale)  # Jr(tau) tau = tau


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2)])
def test_batch_shapes_come_out_as_they_went_in(group, shape):
    g = group.module
    rng = np.random.default_rng(7)
    tau = 0.7 * rng.normal(size=shape + (group.dim,))
    matrix = 3 if group.dim == 3 else 4
    X = g.exp(tau)
    assert X.shape == shape + (matrix, matrix)
    assert g.log(X).shape == shape + (group.dim,)
    for name in ("right_jacobian", "left_jacobian", "right_jacobian_inv", "left_jacobian_inv"):
        J = getattr(g, name)(tau)
        assert J.shape == shape + (group.dim, group.dim)
        flat = getattr(g, name)(tau.reshape(-1, group.dim))
        assert np.array_equal(J.reshape(flat.shape), flat)  # a batch equals its elements one by one
    for element, one in zip(tau.reshape(-1, group.dim), X.reshape(-1, matrix, matrix), strict=True):
        assert np.allclose(g.exp(element), one, atol=1e-15)
