"""Shared test helpers: where the repository's files are, manifold finite differences and random samples."""

from pathlib import Path

import numpy as np

#: The repository's root; the excerpts the tests ship (fixtures/README.md); the shared data beside the
#: repository, where it is (the tests that need it skip, naming it, where it is not).
ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures"
SHARED_DATA = ROOT.parent / "shared" / "data"


def demo_room():
    """The demo room as the shipped models know it: (Scene, (width, height)) of their training renders."""
    from vkfpos_filter.datasets.synthetic import Scene
    from vkfpos_filter.workflows.demo import demo_view

    size, textures = demo_view()
    return Scene.demo(textures), size


def numerical_jacobian(f, x, *, eps=1e-6):
    """Central differences of a vector function f at the vector x: column i is
    (f(x + eps e_i) - f(x - eps e_i)) / (2 eps). Manifold Jacobians are taken by
    writing f on the tangent, e.g. d -> Log(Y^-1 g(X Exp(d))) at d = 0."""
    x = np.asarray(x, dtype=float)
    columns = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        columns.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps))
    return np.stack(columns, axis=-1)


def random_rotvec(rng, angle=None):
    """A rotation vector with a random axis and the given (or a uniform random) angle."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return axis * (rng.uniform(0, np.pi) if angle is None else angle)


def random_tangent(rng, angle=None, scale=1.0):
    return np.concatenate((scale * rng.normal(size=3), random_rotvec(rng, angle)))


def relative_error(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)
