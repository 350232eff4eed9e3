"""Online localization: what `Localizer.step` costs beyond the networks, and `vkfpos run --camera` end to end.

Run: python benchmarks/online.py [--frames N]

Per frame with the shipped demo models (128x96): the whole step, and inside the same step the time spent
in onnxruntime and in preprocessing (timed around those calls); the overhead is the step less that time
(the filter, the output decoding, the checks, the bookkeeping), median and p99, for lag 0 and lag 30,
also without the output decoding (timed apart)
(fixed noise: the adaptive refits at frames 40, 80, 160, ... are reported apart, in the step and on a
thread). End to end: frames
per second of `vkfpos run --camera VIDEO` on a rendered video, whole process included, against the
offline `vkfpos run` on the same frames as a folder of images.
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from vkfpos_filter import Localizer, load_models
from vkfpos_filter.demo import DEMO_MODELS, demo_sequence


def overheads(models, images, times, lag):
    """Step times and, inside the same steps, the time in the networks (onnxruntime) and preprocessing."""
    from vkfpos_filter import localizer as module

    inside = [0.0]

    def timed(function, total=inside):
        def wrapper(*args, **kwargs):
            began = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                total[0] += time.perf_counter() - began

        return wrapper

    for model in (models.encoder, models.apr_head, models.rpr_head, models.apr, models.rpr):
        if model is not None:
            model._run = timed(model._run)
    real_preprocess = module.preprocess
    module.preprocess = timed(real_preprocess)
    localizer = Localizer(models, noise="fixed", lag=lag)
    decoding = [0.0]
    for decoder in (localizer._decode_apr, localizer._decode_rpr):  # the output decoding, timed apart
        decoder.row = timed(decoder.row, decoding)
    step, pieces, decoded = [], [], []
    try:
        for image, t in zip(images, times, strict=True):
            inside[0] = decoding[0] = 0.0
            began = time.perf_counter()
            localizer.step(image, t)
            step.append(time.perf_counter() - began)
            pieces.append(inside[0])
            decoded.append(decoding[0])
    finally:
        module.preprocess = real_preprocess
        for model in (models.encoder, models.apr_head, models.rpr_head, models.apr, models.rpr):
            if model is not None:
                del model._run
    step, pieces, decoded = (np.asarray(a)[5:] for a in (step, pieces, decoded))  # the first frames load kernels
    extra, beyond = (step - pieces) * 1e6, (step - pieces - decoded) * 1e6
    return (np.median(step) * 1e3, np.median(pieces) * 1e3, np.median(extra), np.percentile(extra, 99),
            np.median(decoded) * 1e6, np.median(beyond), np.percentile(beyond, 99))  # fmt: skip


def frames_per_second(command, frames):
    began = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return frames / (time.perf_counter() - began)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    args = parser.parse_args()
    models = load_models(DEMO_MODELS)
    sequence = demo_sequence(args.frames, seed=31, size=(128, 96))
    images = [sequence.read_image(i) for i in range(len(sequence))]
    print("| lag | step median (ms) | networks + preprocessing (ms) | overhead median (us) | overhead p99 (us) "
          "| of which output decoding (us) | overhead less decoding, median (us) | p99 (us) |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for lag in (0, 30):
        row = overheads(models, images, sequence.timestamps, lag)
        print(f"| {lag} | {row[0]:.2f} | {row[1]:.2f} | " + " | ".join(f"{v:.0f}" for v in row[2:]) + " |")
    for background in (False, True):
        adaptive = Localizer(models, noise="adaptive", background_refits=background)
        adaptive.warm_up(images[0])
        refits, steps = [], []
        for i, image in enumerate(images):
            began = time.perf_counter()
            adaptive.step(image, sequence.timestamps[i])
            steps.append(time.perf_counter() - began)
            if i in (40, 80, 160, 320):
                refits.append(f"frame {i}: {1e3 * steps[-1]:.1f} ms")
        how = "on a thread (background_refits=True)" if background else "in the step"
        print(
            f"\nadaptive refits {how}, the step at the refit frame: {', '.join(refits)}; every step: max "
            f"{1e3 * max(steps):.1f} ms, p99 {1e3 * np.percentile(steps, 99):.2f} ms"
        )
    with tempfile.TemporaryDirectory() as scratch:
        video, folder = Path(scratch) / "room.avi", Path(scratch) / "images"
        folder.mkdir()
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
        for i, image in enumerate(images):
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(folder / f"{i:06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        base = [sys.executable, "-m", "vkfpos_filter", "run", "--models", str(DEMO_MODELS), "-o"]
        live = frames_per_second(base + [str(Path(scratch) / "live.tum"), "--camera", str(video)], len(images))
        offline = frames_per_second(base + [str(Path(scratch) / "off.tum"), str(folder), "--quiet"], len(images))
    print(f"\nend to end, whole process: `run --camera VIDEO` {live:.0f} frames/s, offline `run` {offline:.0f}")


if __name__ == "__main__":
    main()
