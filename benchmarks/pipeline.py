"""Time per frame of the image-to-trajectory pipeline on a ResNet34-sized network.

Run: python benchmarks/pipeline.py [--frames 48] [--batch 8]   (needs torch to export the models)

A VKFPos network with a ResNet34 backbone and random weights is exported in the
shared-encoder form and in the full form, at 256x341 input. On PNG frames of the
synthetic scene it measures, in one run:
- the encoder alone on preprocessed frames (the floor);
- `localize(mode="filter")` with the shared encoder (decode overlapped with inference);
- the same with decoding in the main thread (the overlap's gain);
- full APR and RPR models frame by frame: three encoder passes per frame;
- the shared set quantized to int8 by `vkfpos quantize`'s defaults (calibrated on another sequence of
  the scene): its encoder alone and `localize(mode="filter")`, against the fp32 ones.
Models are loaded as `vkfpos run` loads them for recorded frames (onnxruntime's threads spinning).
Targets: filter <= 1.15x the encoder alone; >= 2.5x faster than the full models.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.localization.pipeline import localize
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.networks.preprocessing import preprocess
from vkfpos_filter.workflows.quantization import quantize_models


def export(folder, full):
    import torch
    from vkfpos_models.export import export_models
    from vkfpos_models.networks import VKFPosNet

    torch.manual_seed(0)
    stats = {
        "resize": "exact=256x341",
        "pixel_mean": [0.485, 0.456, 0.406],
        "pixel_std": [0.229, 0.224, 0.225],
        "apr_translation_mean": [0, 0, 0],
        "apr_translation_std": [1, 1, 1],
        "rpr_translation_mean": [0, 0, 0],
        "rpr_translation_std": [0.01, 0.01, 0.01],
    }
    export_models(VKFPosNet("resnet34", 2048), folder, stats, input_size=(256, 341), full=full)


def timed(f):
    start = time.perf_counter()
    f()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--batch", type=int, default=8)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        write_dataset(scratch / "data", frames=args.frames, sequences=1, size=(341, 256), progress=False)
        write_dataset(scratch / "calibration", frames=32, sequences=1, seed=1, size=(341, 256), progress=False)
        sequence = open_dataset(scratch / "data")[0]
        export(scratch / "shared", full=False)
        export(scratch / "full", full=True)
        quantize_models(scratch / "shared", scratch / "int8", open_dataset(scratch / "calibration")[0], frames=32)
        shared, full, int8 = (load_models(scratch / name, spinning=True) for name in ("shared", "full", "int8"))
        frames = np.stack([preprocess(sequence.read_image(i), shared.image_spec) for i in range(len(sequence))])

        def encoder_only(models):
            for start in range(0, len(frames), args.batch):
                models.encoder(image=frames[start : start + args.batch])

        for models in (shared, int8):  # warm up every session before timing
            encoder_only(models)
            localize(sequence, models, "filter", batch=args.batch, progress=False)
        localize(sequence, full, "filter", batch=1, progress=False)
        n = len(sequence)
        encoder = timed(lambda: encoder_only(shared)) / n
        overlap = timed(lambda: localize(sequence, shared, "filter", batch=args.batch, workers=1, progress=False)) / n
        inline = timed(lambda: localize(sequence, shared, "filter", batch=args.batch, workers=0, progress=False)) / n
        full_time = timed(lambda: localize(sequence, full, "filter", batch=1, progress=False)) / n
        encoder8 = timed(lambda: encoder_only(int8)) / n
        inline8 = timed(lambda: localize(sequence, int8, "filter", batch=args.batch, workers=0, progress=False)) / n
    print(f"{n} frames at 341x256 (input 256x341), ResNet34 backbone, batch {args.batch}\n")
    print("| what | ms / frame | ratio |")
    print("|---|---:|---:|")
    print(f"| encoder alone (preprocessed frames) | {1e3 * encoder:.1f} | 1.00x |")
    print(
        f"| mode=filter, shared encoder, decode overlapped | {1e3 * overlap:.1f} | {overlap / encoder:.2f}x encoder |"
    )
    print(f"| mode=filter, shared encoder, decode inline | {1e3 * inline:.1f} | {inline / overlap:.2f}x overlapped |")
    print(
        f"| mode=filter, full APR + RPR models, frame by frame | {1e3 * full_time:.1f} | "
        f"{full_time / overlap:.2f}x slower than shared |"
    )
    print(f"| int8 encoder alone | {1e3 * encoder8:.1f} | {encoder / encoder8:.2f}x faster than fp32 |")
    print(
        f"| mode=filter, int8 shared set, decode inline | {1e3 * inline8:.1f} | "
        f"{inline / inline8:.2f}x faster than fp32 |"
    )


if __name__ == "__main__":
    main()
