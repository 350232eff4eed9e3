"""A motion layer that reads the camera's motion from two images and one inverse-depth map.

Direct photometric alignment (Lucas-Kanade on SE(3), as in DTAM or LSD-SLAM's tracking, here
without parameters): every pixel of the previous grey image, lifted to 3-D by the inverse depth
the encoder predicts, is moved by the motion (t, theta) of the current camera in the previous one
and projected into the current image. Gauss-Newton on the photometric residuals

    r = I_curr(pi(R^T (m - rho t))) - I_prev(m),    m = (x, y, 1), rho the inverse depth

runs coarse to fine over an image pyramid, so that motions of a few pixels converge and the last
level resolves a fraction of a pixel. Only ONNX operators that onnxruntime's CPU build runs are
used (GridSample, Resize, elementwise arithmetic); the 6x6 normal equations are solved by an
unrolled Cholesky factorization.

Image coordinates are GridSample's (``align_corners=False``): -1 and 1 are the outer edges of the
image, so a pixel-centred pinhole camera with focal f and principal point at the image centre has
focal ``(2 f / W, 2 f / H)`` in these units at every pyramid level.
"""

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["PhotometricMotion", "cholesky_solve"]


def cholesky_solve(H, g):
    """x with H x = g for symmetric positive definite H (N, n, n) and g (N, n), by an unrolled
    Cholesky factorization (elementwise operators only, so that it exports to any ONNX runtime)."""
    n = H.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = H[:, j, j] - sum((L[j][k] ** 2 for k in range(j)), torch.zeros_like(H[:, 0, 0]))
        L[j][j] = torch.sqrt(s)
        for i in range(j + 1, n):
            s = H[:, i, j] - sum((L[i][k] * L[j][k] for k in range(j)), torch.zeros_like(H[:, 0, 0]))
            L[i][j] = s / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (g[:, i] - sum((L[i][k] * y[k] for k in range(i)), torch.zeros_like(g[:, 0]))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), torch.zeros_like(g[:, 0]))) / L[i][i]
    return torch.stack(x, dim=1)


def rotation_matrix(theta):
    """Rodrigues: rotation vectors (N, 3) -> (N, 3, 3), smooth at zero."""
    angle2 = (theta**2).sum(dim=1, keepdim=True)
    angle = torch.sqrt(angle2 + 1e-12)
    a = torch.sin(angle) / angle
    b = (1.0 - torch.cos(angle)) / (angle2 + 1e-12)
    x, y, z = theta.unbind(1)
    zero = torch.zeros_like(x)
    K = torch.stack((zero, -z, y, z, zero, -x, -y, x, zero), dim=1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=theta.dtype, device=theta.device).expand_as(K)
    return eye + a.unsqueeze(2) * K + b.unsqueeze(2) * (K @ K)


def _blur(image):
    """3x3 binomial smoothing (N, 1, h, w), edges replicated: keeps the gradients of aliased texels sane."""
    x = F.pad(image, (1, 1, 1, 1), mode="replicate")
    x = 0.25 * (x[:, :, :, :-2] + 2.0 * x[:, :, :, 1:-1] + x[:, :, :, 2:])  # (1, 2, 1) / 4 along x, then y
    return 0.25 * (x[:, :, :-2] + 2.0 * x[:, :, 1:-1] + x[:, :, 2:])


def _gradients(image):
    """Central differences (N, 1, h, w) -> (d/dx, d/dy) per pixel, edges replicated."""
    padded = F.pad(image, (1, 1, 1, 1), mode="replicate")
    gx = 0.5 * (padded[:, :, 1:-1, 2:] - padded[:, :, 1:-1, :-2])
    gy = 0.5 * (padded[:, :, 2:, 1:-1] - padded[:, :, :-2, 1:-1])
    return gx, gy


def _grid(h, w, dtype, device):
    """Pixel centres in GridSample's units: (1, h, w) x and y."""
    x = (torch.arange(w, dtype=dtype, device=device) + 0.5) * (2.0 / w) - 1.0
    y = (torch.arange(h, dtype=dtype, device=device) + 0.5) * (2.0 / h) - 1.0
    return x.view(1, 1, w).expand(1, h, w), y.view(1, h, 1).expand(1, h, w)


class PhotometricMotion(nn.Module):
    """(grey_prev, grey_curr (N, 1, H, W), inverse_depth (N, 1, h, w) of the previous frame, 1/m) ->
    the motion (t (N, 3) m, theta (N, 3) rad) of the current camera in the previous one, and the
    last level's statistics (N, 8): log of the normal matrix's diagonal (6), the RMS residual and
    the share of pixels used.

    Parameters
    ----------
    focal : (float, float)
        Focal lengths in GridSample units, (2 fx / W, 2 fy / H).
    levels : int
        Pyramid levels (halving each time).
    iterations : int or sequence of int
        Gauss-Newton steps per level, one number for all or one per level from the coarsest.
    huber : float
        Residual (normalized grey units) above which a pixel's weight falls as 1/|r| (occlusions,
        pixels leaving the view).
    damping : float
        Levenberg damping, relative to the mean of the normal matrix's diagonal.
    """

    def __init__(self, focal, levels=3, iterations=3, huber=0.3, damping=1e-4):
        super().__init__()
        self.focal = (float(focal[0]), float(focal[1]))
        self.levels, self.huber, self.damping = int(levels), huber, damping
        if isinstance(iterations, int):
            iterations = (iterations,) * self.levels
        if len(iterations) != self.levels:
            raise ValueError(f"{len(iterations)} iteration counts for {self.levels} levels")
        self.iterations = tuple(int(k) for k in iterations)

    def forward(self, grey_prev, grey_curr, inverse_depth):
        n = grey_prev.shape[0]
        pyramid = [(_blur(grey_prev), _blur(grey_curr))]
        for _ in range(self.levels - 1):
            a, b = pyramid[-1]
            pyramid.append((F.avg_pool2d(a, 2), F.avg_pool2d(b, 2)))
        t = torch.zeros(n, 3, dtype=grey_prev.dtype, device=grey_prev.device)
        theta = torch.zeros_like(t)
        stats = None
        for (prev, curr), iterations in zip(reversed(pyramid), self.iterations, strict=True):
            rho = F.interpolate(inverse_depth, size=prev.shape[-2:], mode="bilinear", align_corners=False)
            for _ in range(iterations):
                step, stats = self.gauss_newton_step(prev, curr, rho, t, theta)
                t, theta = t + step[:, :3], theta + step[:, 3:]
        return t, theta, stats

    def gauss_newton_step(self, prev, curr, rho, t, theta):
        """One Gauss-Newton step at one level: the increment (N, 6) of (t, theta) and the statistics."""
        n, _, h, w = prev.shape
        fx, fy = self.focal
        gx0, gy0 = _grid(h, w, prev.dtype, prev.device)
        m = torch.stack((gx0 / fx, gy0 / fy, torch.ones_like(gx0)), dim=1).reshape(1, 3, h * w)  # (1, 3, P)
        rho = rho.reshape(n, 1, h * w)
        R_T = rotation_matrix(theta).transpose(1, 2)
        q = R_T @ (m - rho * t.unsqueeze(2))  # (N, 3, P), the point in the current camera up to scale
        qx, qy, qz = q.unbind(1)
        qz = torch.clamp(qz, min=1e-3)
        u, v = fx * qx / qz, fy * qy / qz  # (N, P), GridSample units
        grid = torch.stack((u, v), dim=2).view(n, h, w, 2)
        dx, dy = _gradients(curr)
        sampled = F.grid_sample(torch.cat((curr, dx, dy), dim=1), grid, align_corners=False, padding_mode="border")
        sampled = sampled.reshape(n, 3, h * w)
        residual = sampled[:, 0] - prev.reshape(n, h * w)
        # image gradient in GridSample units (pixels are 2 / w wide), times d(u, v)/dq
        Iu, Iv = sampled[:, 1] * (0.5 * w), sampled[:, 2] * (0.5 * h)
        a, b = Iu * fx / qz, Iv * fy / qz
        dq = torch.stack((a, b, -(a * qx + b * qy) / qz), dim=1)  # dI/dq (N, 3, P)
        # dq/dt = -rho R^T, dq/dtheta = [q]x (a right perturbation of R): dI/dtheta = dI/dq x q
        J_t = -rho * (R_T.transpose(1, 2) @ dq)
        J_theta = torch.stack(
            (dq[:, 1] * qz - dq[:, 2] * qy, dq[:, 2] * qx - dq[:, 0] * qz, dq[:, 0] * qy - dq[:, 1] * qx), dim=1
        )
        J = torch.cat((J_t, J_theta), dim=1)  # (N, 6, P)
        inside = ((u.abs() < 1.0) & (v.abs() < 1.0)).to(prev.dtype)
        weight = inside * self.huber / torch.maximum(residual.abs(), torch.full_like(residual, self.huber))
        H = (J * weight.unsqueeze(1)) @ J.transpose(1, 2)
        g = (J * (weight * residual).unsqueeze(1)).sum(dim=2)
        diagonal = torch.diagonal(H, dim1=1, dim2=2)
        eye = torch.eye(6, dtype=H.dtype, device=H.device).unsqueeze(0)
        lam = self.damping * diagonal.mean(dim=1, keepdim=True).unsqueeze(2) + 1e-9
        step = -cholesky_solve(H + lam * eye, g)
        used = inside.mean(dim=1, keepdim=True)
        rms = torch.sqrt((inside * residual**2).sum(dim=1, keepdim=True) / (inside.sum(dim=1, keepdim=True) + 1.0))
        stats = torch.cat((torch.log(diagonal + 1e-9), rms, used), dim=1)
        return step, stats
