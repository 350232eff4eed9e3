"""The two residuals an RGB-D pair gives on its motion, and their joint Gauss-Newton refinement.

For frames i and j and the motion ``U = T_i^-1 T_j = (R, t)``, a point ``X`` of frame i is at
``Y = U^-1 X = R^T (X - t)`` in frame j. Perturbing ``U`` on the right, ``U Exp(delta)``,
``delta = (rho, theta)``, gives ``Y -> Exp(-delta) Y = Y - rho + [Y]x theta`` to first order, so a residual
``r(Y)`` with gradient ``a = dr/dY`` (3,) has ``dr/d delta = a [-I, [Y]x] = (-a, a x Y)``.

Tracks (:class:`Tracks`): point ``X_k = z_k b_k`` of a tracked corner of frame i (``b_k = K^-1 (u_k,
v_k, 1)``) against its pixel ``u'_k`` in frame j::

    r_k = pi(Y_k) - u'_k                                  (2,), pixels
    J_k = P_k [-I, [Y_k]x]                                 P_k = d pi / d Y (2 x 3) at Y_k
    S_k = s^2 I_2 + sigma_z(z_k)^2 g_k g_k^T               g_k = P_k R^T b_k, sigma_z(z) = c z^2

with ``s`` the pixel noise (estimated: ``sum_k r_k^T S_k^-1 r_k = 2 n - 6``) and the depth's noise carried
through ``g_k = d r_k / d z_k``.

Depth (``InverseDepth.residuals``): points ``X_m`` on a grid of frame i's depth image against frame j's
depth image, in inverse depth, where a plane is linear in the pixel coordinates (so that the bilinear
interpolation of frame j's image is exact on the room's planes)::

    r_m = w_j(pi(Y_m)) - 1 / Y_m,z                         w_j = 1 / z_j, bilinear; m^-1
    a_m = grad w_j P_m + e_z / Y_m,z^2                      dr_m / dY_m

The Kinect-like depth noise ``sigma_z = c z^2`` is ``c`` in inverse depth, the same at every range; the
depth residual's scale ``s_w`` is estimated robustly (1.4826 times the median absolute residual, at least
:data:`MIN_INVERSE_DEPTH_STD`). Samples near a depth edge of either frame (the four depths around
disagree by more than :data:`EDGE_SHARE`) or outside frame j are left out: there the interpolation is not
the surface.

:func:`align` minimizes ``sum_k r_k^T S_k^-1 r_k + sum_m rho_H(r_m / s_w)`` by Gauss-Newton from the PnP
motion, with Huber's weights (at :data:`HUBER` standard deviations) on the depth residuals, and returns
the motion with the Gauss-Newton covariance of ``delta``, ``(sum_k J_k^T S_k^-1 J_k + sum_m w_m J_m^T
J_m / s_w^2)^-1``.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..lie import _se3, _so3

__all__ = ["InverseDepth", "Tracks", "align", "projection_jacobian",
           "MIN_PIXEL_STD", "MIN_INVERSE_DEPTH_STD", "EDGE_SHARE", "HUBER", "DEPTH_SAMPLES"]  # fmt: skip

#: The least pixel noise the tracks' covariance assumes (pixels).
MIN_PIXEL_STD = 0.05
#: The least inverse-depth noise the depth residuals assume (1/m): whole millimetres at 1 m, 1e-3 / sqrt(12).
MIN_INVERSE_DEPTH_STD = 3e-4
#: A depth edge: the inverse depths around a pixel spread by more than this share of their value.
EDGE_SHARE = 0.02
#: Huber's threshold on the depth residuals (standard deviations).
HUBER = 2.0
#: About this many depth samples a pair (a grid over frame i).
DEPTH_SAMPLES = 3000
#: Gauss-Newton iterations at most, and the step (norm of delta) below which they stop.
MAX_ITERATIONS, CONVERGED = 10, 1e-5


def projection_jacobian(Y: np.ndarray, K: np.ndarray) -> np.ndarray:
    """d pi / d Y (n, 2, 3) of the pinhole at camera points Y (n, 3)."""
    fx, fy = K[0, 0], K[1, 1]
    x, y, z = Y.T
    P = np.zeros((len(Y), 2, 3))
    P[:, 0, 0], P[:, 0, 2] = fx / z, -fx * x / z**2
    P[:, 1, 1], P[:, 1, 2] = fy / z, -fy * y / z**2
    return P


def _project(Y, K):
    """pi(Y): pixels (n, 2) of camera points Y (n, 3)."""
    return (Y[:, :2] / Y[:, 2:]) * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]


def _in_frame_j(U, X):
    """Y = R^T (X - t) (n, 3), row by row."""
    return (X - U[:3, 3]) @ U[:3, :3]


class Tracks:
    """The inlier tracks of a pair with their noise model, estimated at a motion U (module notes).

    Parameters
    ----------
    U : ndarray of shape (4, 4)
        The motion at which the pixel noise s is estimated (PnP's).
    X, b : ndarray of shape (n, 3)
        Frame i's points and their bearings.
    z : ndarray of shape (n,)
        Their depths (m).
    pixels : ndarray of shape (n, 2)
        Their pixels in frame j.
    K : ndarray of shape (3, 3)
    depth_noise : float
        c of sigma_z = c z^2 (m).
    """

    def __init__(
        self, U: np.ndarray, X: np.ndarray, b: np.ndarray, z: np.ndarray, pixels: np.ndarray, K: np.ndarray,
        depth_noise: float,
    ) -> None:  # fmt: skip
        self.X, self.pixels, self.K = X, pixels, K
        r, _, P = self._at(U)
        g = np.einsum("kij,kj->ki", P, b @ U[:3, :3])  # g_k = P_k R^T b_k
        g2 = np.einsum("ki,ki->k", g, g)
        gr2 = np.divide(np.einsum("ki,ki->k", g, r) ** 2, g2, out=np.zeros(len(g)), where=g2 > 0)  # (g.r)^2/|g|^2
        depth_var = (depth_noise * z**2) ** 2  # sigma_z(z)^2
        r2 = np.einsum("ki,ki->k", r, r)
        s2 = max(float(np.mean(r2)) / 2, MIN_PIXEL_STD**2)
        for _ in range(5):  # s^2 such that sum r^T S^-1 r = 2n - 6
            a = depth_var * g2 / s2  # S_k = s^2 (I + a_k u u^T), u = g_k / |g_k|
            chi2 = float(np.sum(r2 - a / (1 + a) * gr2)) / s2  # Sherman-Morrison
            s2 = max(s2 * chi2 / max(2 * len(r) - 6, 1), MIN_PIXEL_STD**2)
        a = depth_var * g2 / s2
        shrink = np.divide(1 / np.sqrt(1 + a) - 1, g2, out=np.zeros(len(g)), where=g2 > 0)
        self.W = (np.eye(2) + shrink[:, None, None] * g[:, :, None] * g[:, None, :]) / np.sqrt(s2)  # S_k^-1/2
        self.pixel_std = float(np.sqrt(s2))

    def _at(self, U):
        Y = _in_frame_j(U, self.X)
        P = projection_jacobian(Y, self.K)
        r = _project(Y, self.K) - self.pixels  # r_k = pi(Y_k) - u'_k
        return r, np.concatenate((-P, P @ _so3.hat(Y)), axis=2), P  # J_k = P_k [-I, [Y_k]x]

    def residuals(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The whitened residuals ``S_k^-1/2 r_k`` (2n,) and Jacobians ``S_k^-1/2 J_k`` (2n, 6) at U."""
        r, J, _ = self._at(U)
        return np.einsum("kab,kb->ka", self.W, r).reshape(-1), (self.W @ J).reshape(-1, 6)


def _edges(inverse):
    """Where the inverse depths around a pixel (3 x 3) spread by more than EDGE_SHARE, or one is unknown."""
    kernel = np.ones((3, 3), np.uint8)
    spread = cv2.dilate(inverse, kernel) - cv2.erode(inverse, kernel)
    return (spread > EDGE_SHARE * inverse) | (cv2.erode(inverse, kernel) <= 0)


def _bilinear(maps, u):
    """The maps (H, W, c) bilinearly interpolated at pixels u (n, 2) inside them: (n, c)."""
    h, w, c = maps.shape
    flat = maps.reshape(h * w, c)
    corner = np.floor(u)
    fx, fy = (u - corner).T
    k = corner[:, 1].astype(np.intp) * w + corner[:, 0].astype(np.intp)
    top = flat[k] + (flat[k + 1] - flat[k]) * fx[:, None]
    bottom = flat[k + w] + (flat[k + w + 1] - flat[k + w]) * fx[:, None]
    return top + (bottom - top) * fy[:, None]


class InverseDepth:
    """Frame j's inverse depth (1/m) with its gradient (1/m a pixel) and depth edges, for the depth residuals.

    Parameters
    ----------
    depth : ndarray of shape (H, W)
        z-depth (m); 0 or NaN where unknown.
    """

    def __init__(self, depth: np.ndarray) -> None:
        depth = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0)
        self.w = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
        self.edge = _edges(self.w)
        dw_du = cv2.Sobel(self.w, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        dw_dv = cv2.Sobel(self.w, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        self._maps = np.stack((self.w, dw_du, dw_dv, self.edge), axis=-1).astype(np.float64)

    def samples(self, K: np.ndarray, count: int = DEPTH_SAMPLES) -> np.ndarray:
        """Points (m, 3) of this frame on a grid of about ``count`` pixels, away from its depth edges."""
        h, w = self.w.shape
        step = max(int(np.sqrt(h * w / count)), 1)
        v, u = np.mgrid[step // 2 : h : step, step // 2 : w : step].reshape(2, -1)
        keep = ~self.edge[v, u]
        u, v = u[keep], v[keep]
        b = np.column_stack((u, v, np.ones(len(u)))) @ np.linalg.inv(K).T  # b = K^-1 (u, v, 1)
        return b / self.w[v, u, None].astype(np.float64)  # X = z b

    def residuals(self, U: np.ndarray, X: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The depth residuals r (m,) (1/m) and their Jacobians (m, 6) at U of frame i's points X (module
        notes), for the points that land inside this frame and away from its edges."""
        h, w = self.w.shape
        Y = _in_frame_j(U, X)
        Y = Y[Y[:, 2] > 0]
        u = _project(Y, K)
        inside = (u[:, 0] > 1) & (u[:, 0] < w - 2) & (u[:, 1] > 1) & (u[:, 1] < h - 2)
        Y, u = Y[inside], u[inside]
        w_j, dw_du, dw_dv, edge = _bilinear(self._maps, u).T
        keep = edge == 0
        Y, w_j, dw_du, dw_dv = Y[keep], w_j[keep], dw_du[keep], dw_dv[keep]
        P = projection_jacobian(Y, K)
        a = dw_du[:, None] * P[:, 0] + dw_dv[:, None] * P[:, 1]  # grad w_j P_m
        a[:, 2] += 1.0 / Y[:, 2] ** 2  # + e_z / Y_z^2
        r = w_j - 1.0 / Y[:, 2]  # r_m = w_j(pi(Y_m)) - 1 / Y_m,z
        return r, np.concatenate((-a, np.cross(a, Y)), axis=1)  # (-a, a x Y)


def align(
    U: np.ndarray, tracks: Tracks, depth_j: InverseDepth | None = None, X_dense: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The motion U (4, 4) refined on both residuals (module notes) and its tangent covariance (6, 6).

    Parameters
    ----------
    U : ndarray of shape (4, 4)
        The starting motion ``T_i^-1 T_j`` (PnP's).
    tracks : Tracks
        The inlier tracks.
    depth_j, X_dense : InverseDepth and ndarray of shape (m, 3), optional
        Frame j's inverse depth and frame i's depth samples (:meth:`InverseDepth.samples`); without them the
        covariance of U on the tracks alone.
    """
    K = tracks.K
    for _ in range(MAX_ITERATIONS):
        r, J = tracks.residuals(U)
        H, g = J.T @ J, J.T @ r
        if depth_j is None or X_dense is None:
            break
        r, J = depth_j.residuals(U, X_dense, K)
        s_w = max(1.4826 * float(np.median(np.abs(r))), MIN_INVERSE_DEPTH_STD) if len(r) else 1.0
        weight = np.minimum(1.0, HUBER * s_w / np.maximum(np.abs(r), 1e-300)) / s_w**2  # Huber's, over s_w^2
        H, g = H + J.T @ (J * weight[:, None]), g + J.T @ (weight * r)
        delta = -np.linalg.solve(H, g)  # Gauss-Newton: H delta = -g
        U = U @ _se3.exp(delta)
        if np.linalg.norm(delta) < CONVERGED:
            break
    return U, np.linalg.inv(H)
