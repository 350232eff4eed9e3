"""int8 quantization (`vkfpos quantize`) of paper-size and small encoders on this CPU.

Run: python benchmarks/quantize.py [--frames N]   (needs torch, for the export)

Encoders exported by the project's own code (random weights: speed and agreement, not accuracy) at the
input sizes they are used at: ResNet34 at 256x341 (the paper's), a plain stack of eight 3x3 convolutions
(64-512 channels) at 128x171, and the shipped demo encoder at 96x128; each quantized with
`vkfpos_filter.workflows.quantization.quantize_models` (u8 activations, s8 per-channel weights; the convolutional
trunk as QOperator with asymmetric weights, the default, and as QDQ with symmetric ones, and every
operator) calibrated on N frames of the synthetic room (spread over a 300-frame trajectory for the demo
models) preprocessed as the model declares, then timed one frame a call, fp32 and int8 in the same run.
The demo models also get the change of their APR poses and RPR steps and of the APR's and EKF's median
errors on held-out trajectories of their room.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))

from vkfpos_models.export import export_models  # noqa: E402
from vkfpos_models.networks import VKFPosNet  # noqa: E402

from vkfpos_filter import filter_sequence
from vkfpos_filter.datasets import open_dataset  # noqa: E402
from vkfpos_filter.datasets.synthetic import Scene, write_dataset  # noqa: E402
from vkfpos_filter.evaluation.metrics import translation_errors  # noqa: E402
from vkfpos_filter.lie import se3  # noqa: E402
from vkfpos_filter.localization.pipeline import predict  # noqa: E402
from vkfpos_filter.networks.onnx_models import load_model, load_models  # noqa: E402
from vkfpos_filter.networks.preprocessing import preprocess  # noqa: E402
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence  # noqa: E402
from vkfpos_filter.workflows.quantization import quantize_models  # noqa: E402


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


#: (operators, format) of the rows; the first is quantize's default.
VARIANTS = (("trunk", "qoperator"), ("trunk", "qdq"), ("all", "qoperator"))
#: Trajectories of the demo room for the held-out rows (9001 calibrates; none of these chose anything:
#: 9101-9103 chose spreading the calibration frames, they and 9301-9306 keeping the image's convolutions
#: float, and they are left out).
HELD_OUT_SEEDS = (9002, 9104, 9105, *range(9201, 9211))


def _held_out(models, scratch, frames):
    """The demo models quantized as each variant on one trajectory of their room (seed 9001), run on others
    (HELD_OUT_SEEDS): rows of the change of the predictions and the errors per seed, and the speed."""
    calibration = demo_sequence(300, seed=9001, size=(128, 96))  # ``frames`` of it, spread over it
    sequences = [demo_sequence(300, seed=seed, size=(128, 96)) for seed in HELD_OUT_SEEDS]
    p32 = [predict(sequence, load_models(models), progress=False) for sequence in sequences]
    rows, speed = [], {}
    for operators, format in VARIANTS:
        out = scratch / f"demo-int8-{operators}-{format}"
        report = quantize_models(models, out, calibration, frames=frames, operators=operators, format=format)
        speed[operators, format] = report["models"]["encoder.onnx"]
        for seed, sequence, p in zip(HELD_OUT_SEEDS, sequences, p32, strict=True):
            p8 = predict(sequence, load_models(out), progress=False)
            T32, T8 = (se3.from_pose_vector(q.apr_pose) for q in (p, p8))
            U32, U8 = (se3.from_pose_vector(q.rpr_pose) for q in (p, p8))
            step = np.median(np.linalg.norm(p.rpr_pose[:, :3], axis=1))
            ekf = [
                np.median(translation_errors(filter_sequence(q, noise="fixed").poses, sequence.poses)) for q in (p, p8)
            ]
            apr = [np.median(translation_errors(T, sequence.poses)) for T in (T32, T8)]
            rows.append((operators, format, seed, np.median(translation_errors(T8, T32)),
                         np.median(translation_errors(U8, U32)) / step, apr, ekf))  # fmt: skip
    return rows, speed


def _alternating(fp32, int8, sequence, spinning, rounds=8, frames=10):
    """Speedups of each int8 encoder (paths by variant) over the fp32 one (a path), timed alternately in
    this process: each round loads each model alone (no other session's threads alive), warms it up on two
    frames and times ``frames`` frames, one a call. {variant: (lowest, median, highest)} over the rounds."""
    paths = {"fp32": fp32, **int8}
    spec = load_model(fp32).spec
    images = [preprocess(sequence.read_image(i), spec)[None] for i in range(frames)]
    seconds = {name: [] for name in paths}
    for _ in range(rounds):
        for name, path in paths.items():
            model = load_model(path, spinning=spinning)
            for image in images[:2]:
                model(image=image)
            began = time.perf_counter()
            for image in images:
                model(image=image)
            seconds[name].append(time.perf_counter() - began)
            del model
    return {name: np.percentile(np.array(seconds["fp32"]) / np.array(seconds[name]), (0, 50, 100)) for name in int8}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32)
    args = parser.parse_args()
    torch.manual_seed(0)
    print("| encoder | input | operators | format | fp32 ms/frame | int8 ms/frame | speedup | feature cosine |")
    print("|---|---|---|---|---:|---:|---:|---:|")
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
            outs = {}
            for operators, format in VARIANTS:
                outs[operators, format] = scratch / f"{folder.name}-int8-{operators}-{format}"
                report = quantize_models(folder, outs[operators, format], open_dataset(data)[0], frames=args.frames,
                                         operators=operators, format=format)  # fmt: skip
                e = report["models"]["encoder.onnx"]
                print(f"| {name} | {h}x{w} | {operators} | {format} | {e['fp32_ms_per_frame']:.1f} | "
                      f"{e['int8_ms_per_frame']:.1f} | {e['speedup']:.2f}x | {e['feature_cosine']:.5f} |")  # fmt: skip
            if backbone == "resnet34":
                int8 = {variant: out / "encoder.onnx" for variant, out in outs.items()}
                alternating = {spinning: _alternating(folder / "encoder.onnx", int8, open_dataset(data)[0], spinning)
                               for spinning in (True, False)}  # fmt: skip
        rows, speed = _held_out(DEMO_MODELS, scratch, args.frames)
        for (operators, format), e in speed.items():
            print(f"| demo (shipped) | 96x128 | {operators} | {format} | {e['fp32_ms_per_frame']:.2f} | "
                  f"{e['int8_ms_per_frame']:.2f} | {e['speedup']:.2f}x | {e['feature_cosine']:.5f} |")  # fmt: skip
    print("\nResNet34, int8 against fp32 timed alternately in one process (one session alive at a time), 8 rounds")
    print("of 10 frames, with onnxruntime's")
    print("idle threads spinning (as `vkfpos run` on recorded frames and `quantize` time them) and sleeping (as the")
    print("Localizer runs them):\n")
    print("| operators | format | threads | speedup, median over the rounds | lowest - highest |")
    print("|---|---|---|---:|---|")
    for spinning, speedups in alternating.items():
        for (operators, format), (low, median, high) in speedups.items():
            threads = "spinning" if spinning else "sleeping"
            print(f"| {operators} | {format} | {threads} | {median:.2f}x | {low:.2f}-{high:.2f}x |")
    print("\nThe demo models on held-out trajectories of their room (seed 9001 calibrates):\n")
    print("| operators | format | seed | APR poses move (m, median) | RPR steps move (of the median step) "
          "| APR median error (m) | EKF median error (m, fixed noise) |")  # fmt: skip
    print("|---|---|---|---:|---:|---|---|")
    for operators, format, seed, apr_move, rpr_move, apr, ekf in rows:
        print(
            f"| {operators} | {format} | {seed} | {apr_move:.4f} | {100 * rpr_move:.1f} % "
            f"| {apr[0]:.3f} -> {apr[1]:.3f} | {ekf[0]:.3f} -> {ekf[1]:.3f} ({100 * (ekf[1] / ekf[0] - 1):+.1f} %) |"
        )
    print()
    for operators, format in VARIANTS:
        change = [row[-1][1] / row[-1][0] - 1 for row in rows if row[:2] == (operators, format)]
        within = sum(c <= 0.02 for c in change)
        print(f"{operators}, {format}: the EKF's median error at most 2 % worse on {within} of {len(change)}, "
              f"the largest change {100 * max(change):+.1f} %")  # fmt: skip


if __name__ == "__main__":
    main()
