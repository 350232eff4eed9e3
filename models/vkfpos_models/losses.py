"""The Gaussian negative log-likelihood losses of VKFPos.

For each block b (translation, rotation) with predicted mean y_b, log-variance
s_b = log sigma_b^2 and target y_b*::

    L_b = 1/2 ||y_b - y_b*||^2 / sigma_b^2 + k/2 log sigma_b^2

with k = 3 axes per block: the exact negative log-likelihood of N(y_b*, sigma_b^2 I_3),
minimized by sigma_b^2 = ||y_b - y_b*||^2 / 3, the per-axis variance the filter
reads. The paper writes the last term as 1/2 log sigma_b^2 (``paper_form=True``),
which is minimized by sigma_b^2 = ||y_b - y_b*||^2: variances three times too
large for the filter.

L_APR sums the blocks for the absolute pose (T_wc as the pose vector, translation
normalized), L_RPR for the relative pose T_{t-1}^-1 T_t. Rotations are rotation
vectors.
"""

import torch

__all__ = ["gaussian_nll", "inverse_depth_loss", "pose_nll"]


def gaussian_nll(prediction, log_var, target, *, paper_form=False):
    """1/2 ||y - y*||^2 exp(-s) + k/2 s for one block (k/2 -> 1/2 in the paper's form).

    Shapes: prediction and target (N, k), log_var (N, 1); returns (N,).
    """
    squared = ((prediction - target) ** 2).sum(dim=1)
    k = 1 if paper_form else prediction.shape[1]
    return 0.5 * squared * torch.exp(-log_var[:, 0]) + 0.5 * k * log_var[:, 0]


def pose_nll(pose, log_var, target, *, paper_form=False):
    """Mean over the batch of the translation plus rotation block NLL; pose (N, 6), log_var (N, 2)."""
    translation = gaussian_nll(pose[:, :3], log_var[:, :1], target[:, :3], paper_form=paper_form)
    rotation = gaussian_nll(pose[:, 3:], log_var[:, 1:], target[:, 3:], paper_form=paper_form)
    return (translation + rotation).mean()


def inverse_depth_loss(predicted, target):
    """Mean |log predicted - log target| of inverse depths (N, 1, h, w), 1/m: the scale-free error the
    direct motion layer's translation inherits (an inverse depth off by 10 % puts the translation 10 % off)."""
    return torch.abs(torch.log(predicted) - torch.log(target)).mean()
