"""Online localization: what `Localizer.step` costs beyond the networks, and `vkfpos run --camera` end to end.

Run: python benchmarks/online.py [--frames N] [--paced-frames N] [--data ../shared/data/trajectories]
     [--adaptive-only] [--long-frames N]

First, the default adaptive Localizer (learning on a thread, taken up at fixed frames) stepped back to back
over 300 and 1000 frames of fresh demo sequences with the demo models: the step's median, p99 and max;
then over a 12000-frame simulated recording at 200 frames/s, the steps at the take-up frames.

Per frame with the shipped demo models (128x96): the whole step, and inside the same step the time spent
in onnxruntime and in preprocessing (timed around those calls); the overhead is the step less that time
(the filter, the output decoding, the checks, the bookkeeping), median and p99, for lag 0 and lag 30,
also without the output decoding (timed apart) (fixed noise: the adaptive refits at frames 40, 80, 160,
... are reported apart, in the step and on a thread; then, where EM has work, the Localizer's filter on
simulated EuRoC V1_02 network outputs at 30 frames/s). End to end: frames per second of `vkfpos run
--camera VIDEO` on a rendered video, whole process included, against the offline `vkfpos run` on the
same frames as a folder of images.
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
from vkfpos_filter.localization.online_frames import OnlineFrames
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence


def overheads(models, images, times, lag):
    """Step times and, inside the same steps, the time in the networks (onnxruntime) and preprocessing."""
    from vkfpos_filter.localization import online_frames as module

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
    for decoder in (localizer.frames._decode_apr, localizer.frames._decode_rpr):  # the output decoding, timed apart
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


class SimulatedFrames(OnlineFrames):
    """The frames of simulated network outputs (a Predictions) in place of the networks' on the images."""

    def __init__(self, predictions, *args):
        self.simulated = predictions
        super().__init__(*args)

    def observe(self, image, t, depth=None, recorder=None):
        k, f, p = len(self), self.rows, self.simulated
        f["timestamps"].append(t)
        f["apr_pose"].append(p.apr_pose[k])
        f["apr_log_var"].append(p.apr_log_var[k])
        if k > 0:
            f["rpr_pose"].append(p.rpr_pose[k - 1])
            f["rpr_log_var"].append(p.rpr_log_var[k - 1])


class SimulatedNetworks(Localizer):
    """The Localizer's filter fed with simulated network outputs (a Predictions) in place of the networks."""

    def __init__(self, predictions, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.frames = SimulatedFrames(predictions, self.models, self.rpr, self.camera)
        self.reset()


def paced_refits(models, data, frames, rate=30.0):
    """Step times (ms) at 30 frames/s of the adaptive Localizer on simulated EuRoC V1_02 networks (where EM
    has work, unlike with the demo networks), refitting in the step and on a thread."""
    from vkfpos_filter.data.trajectory_io import read_trajectory
    from vkfpos_filter.datasets.simulation import simulate_predictions

    truth = read_trajectory(data / "V102_groundtruth.csv")
    keep = slice(0, 7 * frames, 7)  # 1/7 of the 200 Hz ground truth, as benchmarks/adaptive.py
    p = simulate_predictions(truth.timestamps[keep], truth.poses[keep], apr_sigma=(0.2, 0.05),
                             rpr_sigma=(0.01, 0.005), seed=1)  # fmt: skip
    rows = []
    for background in (False, True):
        localizer, steps = SimulatedNetworks(p, models, noise="adaptive", background_refits=background), []
        for k in range(len(p)):
            began = time.perf_counter()
            localizer.step(None, p.timestamps[k])
            steps.append(time.perf_counter() - began)
            time.sleep(max(0.0, 1.0 / rate - steps[-1]))
        steps = 1e3 * np.asarray(steps)
        at = [steps[k] for k in (40, 45, 160, 180, 640, 720, 1280, 1440) if k < len(steps)]
        rows.append((background, at, steps.max(), np.percentile(steps, 99), int(np.sum(steps > 1e3 / rate))))
    return rows


def adaptive_latency(models, frames):
    """Step times (ms) of the default adaptive Localizer (learning on a thread), called back to back over
    ``frames`` frames of a fresh demo sequence: median, p99, max, and the steps at the take-up frames."""
    from vkfpos_filter.fusion.refit_schedule import refit_frames, take_up_frame

    sequence = demo_sequence(frames, seed=32, size=(128, 96))
    images = [sequence.read_image(i) for i in range(frames)]
    localizer = Localizer(models, noise="adaptive")
    localizer.warm_up(images[0])
    steps = []
    for i, image in enumerate(images):
        began = time.perf_counter()
        localizer.step(image, sequence.timestamps[i])
        steps.append(time.perf_counter() - began)
    steps = 1e3 * np.asarray(steps)
    take_ups = [take_up_frame(c) for c in refit_frames(frames)]
    return np.median(steps), np.percentile(steps, 99), steps.max(), [(k, steps[k]) for k in take_ups]


def long_run(models, data, frames, rate):
    """Step times (ms) of the default adaptive Localizer on a long simulated recording (EuRoC V1_02 at 200 Hz,
    there and back) fed at ``rate`` frames/s: median, p99, and the steps at the take-up frames."""
    from vkfpos_filter.data.trajectory_io import read_trajectory
    from vkfpos_filter.datasets.simulation import simulate_predictions
    from vkfpos_filter.fusion.refit_schedule import refit_frames, take_up_frame

    truth = read_trajectory(data / "V102_groundtruth.csv")
    there_and_back = np.concatenate([np.arange(len(truth.timestamps)), np.arange(len(truth.timestamps) - 2, -1, -1)])
    index = there_and_back[:frames]
    p = simulate_predictions(0.005 * np.arange(frames), truth.poses[index], apr_sigma=(0.2, 0.05),
                             rpr_sigma=(0.01, 0.005), seed=1)  # fmt: skip
    localizer, steps = SimulatedNetworks(p, models, noise="adaptive"), []
    for k in range(frames):
        began = time.perf_counter()
        localizer.step(None, p.timestamps[k])
        steps.append(time.perf_counter() - began)
        time.sleep(max(0.0, 1.0 / rate - steps[-1]))
    steps = 1e3 * np.asarray(steps)
    return np.median(steps), np.percentile(steps, 99), [(c, steps[take_up_frame(c)]) for c in refit_frames(frames)]


def frames_per_second(command, frames):
    began = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return frames / (time.perf_counter() - began)


def main():
    from vkfpos_filter.fusion.refit_schedule import take_up_frame

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--paced-frames", type=int, default=1300, help="frames of the paced refit part (0: skip)")
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajectories"
    parser.add_argument("--data", type=Path, default=shared, help="the shared trajectories (the paced refit part)")
    parser.add_argument("--adaptive-only", action="store_true", help="only the adaptive step latency")
    parser.add_argument("--long-frames", type=int, default=12000, help="frames of the long adaptive run (0: skip)")
    args = parser.parse_args()
    models = load_models(DEMO_MODELS)
    print("| adaptive, frames | step median (ms) | p99 (ms) | max (ms) | steps at the take-up frames (ms) |")
    print("|---:|---:|---:|---:|---|")
    for frames in (300, 1000):
        median, p99, longest, at = adaptive_latency(models, frames)
        cells = ", ".join(f"{k}: {v:.1f}" for k, v in at)
        print(f"| {frames} | {median:.2f} | {p99:.2f} | {longest:.1f} | {cells} |")
    if args.long_frames and (args.data / "V102_groundtruth.csv").is_file():
        median, p99, at = long_run(models, args.data, args.long_frames, rate=200.0)
        cells = ", ".join(f"{take_up_frame(c)}: {v:.1f}" for c, v in at)
        print(f"\n{args.long_frames} frames of simulated EuRoC V1_02 networks at 200 frames/s: step median "
              f"{median:.2f} ms, p99 {p99:.2f} ms; the steps at the take-up frames (ms): {cells}")  # fmt: skip
    if args.adaptive_only:
        return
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
    if args.paced_frames and (args.data / "V102_groundtruth.csv").is_file():
        print(f"\nadaptive Localizer at 30 frames/s on simulated EuRoC V1_02 networks, {args.paced_frames} frames:\n")
        print("| refits | step at frames 40 / 45 / 160 / 180 / 640 / 720 / 1280 / 1440 (ms) | longest step (ms) "
              "| p99 (ms) | over 33 ms |")  # fmt: skip
        print("|---|---|---:|---:|---:|")
        for background, at, longest, p99, late in paced_refits(models, args.data, args.paced_frames):
            where = "on a thread" if background else "in the step"
            print(f"| {where} | {' / '.join(f'{v:.1f}' for v in at)} | {longest:.1f} | {p99:.2f} | {late} |")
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
