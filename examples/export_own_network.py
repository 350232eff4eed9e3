"""Export your own torch network to the vkfpos contract and plug it in.

A stand-in "network" (replace it with yours) is exported to ONNX as an APR and an
RPR full model, its metadata is built with ModelSpec.build and written with
vkfpos_filter.networks.onnx_models.write_metadata
(the same as `vkfpos annotate`), and the pipeline runs it. Needs torch.
Run: python examples/export_own_network.py [OUT_DIR]
"""

import sys
from pathlib import Path

import torch
from torch import nn

from vkfpos_filter.localization.pipeline import localize
from vkfpos_filter.networks.contract import ModelSpec
from vkfpos_filter.networks.onnx_models import load_models, write_metadata
from vkfpos_filter.workflows.demo import demo_sequence


class MyAPR(nn.Module):
    """image (N, 3, H, W) -> pose (N, 6) = (t, rotation vector), log_var (N, 2) per block."""

    def __init__(self):
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(3, 8, 3, 2, 1), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.pose = nn.Linear(8, 6)
        self.log_var = nn.Linear(8, 2)

    def forward(self, image):
        f = self.features(image)
        return self.pose(f), self.log_var(f)


class MyRPR(nn.Module):
    """(image_prev, image_curr) -> relative pose of the current frame in the previous one."""

    def __init__(self):
        super().__init__()
        self.apr = MyAPR()

    def forward(self, image_prev, image_curr):
        (p0, s0), (p1, s1) = self.apr(image_prev), self.apr(image_curr)
        return 0.01 * (p1 - p0), s0 + s1


def export(module, inputs, names, path):
    torch.onnx.export(
        module.eval(),
        inputs,
        str(path),
        input_names=names,
        output_names=["pose", "log_var"],
        dynamic_axes={n: {0: "N"} for n in names + ["pose", "log_var"]},
        opset_version=17,
        dynamo=False,
    )


def main(out_dir="vkfpos-example-export"):
    out = Path(out_dir)
    (out / "models").mkdir(parents=True, exist_ok=True)
    image = torch.randn(1, 3, 96, 128)
    export(MyAPR(), (image,), ["image"], out / "raw_apr.onnx")
    export(MyRPR(), (image, image), ["image_prev", "image_curr"], out / "raw_rpr.onnx")
    for role in ("apr", "rpr"):
        spec = ModelSpec.build(
            role,
            resize="exact=96x128",
            crop="none",
            pixel_mean=(0.485, 0.456, 0.406),
            pixel_std=(0.229, 0.224, 0.225),
            rotation="rotvec",
            log_var="block",
        )
        write_metadata(out / f"raw_{role}.onnx", out / "models" / f"{role}.onnx", spec.to_metadata())
    models = load_models(out / "models")  # checks inputs, outputs and metadata
    trajectory, predictions = localize(demo_sequence(frames=20, seed=3), models, mode="smooth", progress=False)
    print(f"plugged in: {len(trajectory)} poses from an untrained network (errors are large, the plumbing works)")


if __name__ == "__main__":
    main(*sys.argv[1:])
