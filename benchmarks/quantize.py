"""int8 quantization (`vkfpos quantize`) of paper-size and small encoders on this CPU.

Run: python benchmarks/quantize.py [--frames N]   (needs torch, for the export)

Encoders exported by the project's own code (random weights: speed and agreement, not accuracy) at the
input sizes they are used at: ResNet34 at 256x341 (the paper's), a plain stack of eight 3x3
convolutions (64-512 channels) at 128x171, and the shipped demo encoder at 96x128; each quantized with
`vkfpos_filter.quantization.quantize_models` (static QDQ, u8 activations, s8 per-channel weights)
calibrated on N frames of the synthetic room preprocessed as the model declares, then timed one frame
a call, fp32 and int8 in the same run. The demo models also get the change of their APR poses and of
the EKF's median error on a held-out trajectory of their room.
"""

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))

from vkfpos_models.export import export_models  # noqa: E402
from vkfpos_models.networks import VKFPosNet  # noqa: E402

from vkfpos_filter import filter_sequence, se3  # noqa: E402
from vkfpos_filter.datasets import open_dataset  # noqa: E402
from vkfpos_filter.datasets.synthetic import Scene, write_dataset  # noqa: E402
from vkfpos_filter.demo import DEMO_MODELS, demo_sequence  # noqa: E402
from vkfpos_filter.metrics import translation_errors  # noqa: E402
from vkfpos_filter.onnx_models import load_models  # noqa: E402
from vkfpos_filter.pipeline import predict  # noqa: E402
from vkfpos_filter.quantization import quantize_models  # noqa: E402


class ConvStack(nn.Module):
    """Eight 3x3 convolutions, 64 to 512 channels (the encoder pools the map they give)."""

    def __init__(self):
        super().__init__()
        widths, layers, previous = (64, 64, 128, 128, 256, 256, 512, 512), [], 3
        for i, width in enumerate(widths):
            layers += [nn.Conv2d(previous, width, 3, 2 if i % 2 == 0 else 1, 1), nn.ReLU()]
            previous = width
        self.body = nn.Sequential(*layers)

    def forward(self, x):
        return self.body(x)


def _stats(resize):
    zeros, ones = [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]
    return {"resize": resize, "pixel_mean": [0.485, 0.456, 0.406], "pixel_std": [0.229, 0.224, 0.225],
            "apr_translation_mean": zeros, "apr_translation_std": ones, "rpr_translation_mean": zeros,
            "rpr_translation_std": ones}  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32)
    args = parser.parse_args()
    torch.manual_seed(0)
    print("| encoder | input | fp32 ms/frame | int8 ms/frame | speedup | feature cosine |")
    print("|---|---|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        cases = [("ResNet34", "resnet34", (256, 341), None), ("3x3 conv stack", None, (128, 171), ConvStack())]
        for name, backbone, (h, w), body in cases:
            data = write_dataset(scratch / f"data-{name[:3]}", frames=args.frames, sequences=1, size=(w, h),
                                 scene=Scene.demo(), progress=False)  # fmt: skip
            net = VKFPosNet(backbone or "tiny", 512 if body is not None else 2048)
            if body is not None:
                net.encoder.backbone, net.encoder.project = body, nn.Linear(512, 512)
            folder = scratch / name.replace(" ", "")
            export_models(net, folder, _stats(f"exact={h}x{w}"), input_size=(h, w))
            report = quantize_models(folder, scratch / f"{folder.name}-int8", open_dataset(data)[0], frames=args.frames)
            e = report["models"]["encoder.onnx"]
            print(f"| {name} | {h}x{w} | {e['fp32_ms_per_frame']:.1f} | {e['int8_ms_per_frame']:.1f} | "
                  f"{e['speedup']:.2f}x | {e['feature_cosine']:.5f} |")  # fmt: skip
        calibration = demo_sequence(args.frames, seed=9001, size=(128, 96))
        report = quantize_models(DEMO_MODELS, scratch / "demo-int8", calibration, frames=args.frames)
        e = report["models"]["encoder.onnx"]
        print(f"| demo (shipped) | 96x128 | {e['fp32_ms_per_frame']:.2f} | {e['int8_ms_per_frame']:.2f} | "
              f"{e['speedup']:.2f}x | {e['feature_cosine']:.5f} |")  # fmt: skip
        held_out = demo_sequence(300, seed=9002, size=(128, 96))
        fp32, int8 = load_models(DEMO_MODELS), load_models(scratch / "demo-int8")
        p32, p8 = predict(held_out, fp32, progress=False), predict(held_out, int8, progress=False)
        apr_change = np.median(
            translation_errors(se3.from_pose_vector(p8.apr_pose), se3.from_pose_vector(p32.apr_pose))
        )
        ekf = [np.median(translation_errors(filter_sequence(p).poses, held_out.poses)) for p in (p32, p8)]
        apr = [np.median(translation_errors(se3.from_pose_vector(p.apr_pose), held_out.poses)) for p in (p32, p8)]
    print(f"\ndemo models on a held-out trajectory (seed 9002): APR poses move by {apr_change:.4f} m (median); "
          f"APR median error {apr[0]:.3f} -> {apr[1]:.3f} m, EKF {ekf[0]:.3f} -> {ekf[1]:.3f} m")  # fmt: skip


if __name__ == "__main__":
    main()
