"""A pose-only APR as a user has it (AtLoc-like, no variance head, logq rotations), exported with a plain
``torch.onnx.export``, annotated and run in all three modes — with no RPR at all.

The network is written here (random weights; put yours in its place). `vkfpos annotate` maps the
export's tensor names to the contract's and detects that it reports no variance, and `vkfpos run`
filters and smooths its poses with a constant-velocity motion prior. Needs torch (the `[train]` extra).
Run: python examples/foreign_apr.py [OUT_DIR]
"""

import sys
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from vkfpos_filter.cli import main as vkfpos


class AtLocLike(nn.Module):
    """image (N, 3, H, W) -> pose (N, 6): translation and the log quaternion (AtLoc's output)."""

    def __init__(self):
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(3, 16, 5, 2, 2), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.fc = nn.Linear(16, 64)
        self.xyz = nn.Linear(64, 3)
        self.wpqr = nn.Linear(64, 3)

    def forward(self, x):
        f = F.relu(self.fc(self.features(x)))
        f = F.dropout(f, p=0.5, training=self.training)  # as AtLoc; model.eval() turns it off in the export
        return torch.cat((self.xyz(f), 0.1 * self.wpqr(f)), dim=1)


def main(out_dir="vkfpos-example-foreign"):
    out = Path(out_dir)
    (out / "models").mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    network = AtLocLike().eval()
    raw = out / "atloc.onnx"
    torch.onnx.export(network, (torch.zeros(1, 3, 96, 128),), str(raw))  # as a user exports it: x -> cat
    assert vkfpos(["synth", str(out / "data"), "--frames", "30", "--sequences", "1", "--size", "128x96"]) == 0
    annotated = out / "models" / "apr.onnx"
    status = vkfpos(
        ["annotate", str(raw), "-o", str(annotated), "--role", "apr", "--rotation", "logq", "--resize", "exact=96x128"]
    )
    assert status == 0, "the annotated model does not fit the contract"
    for mode in ("single", "filter", "smooth"):
        trajectory = out / f"{mode}.tum"
        assert vkfpos(["run", "--models", str(out / "models"), str(out / "data"), "-o", str(trajectory),
                       "--mode", mode, "--quiet"]) == 0  # fmt: skip
        print(f"{mode}: wrote {trajectory}")


if __name__ == "__main__":
    main(*sys.argv[1:])
