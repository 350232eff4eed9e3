"""Where users wait before any work: the first run's compiling, and a warm process's start-up.

Run: python benchmarks/startup.py [--frames 300]

In one run: a cold `vkfpos demo` (an empty numba cache of its own), as it runs (the numpy references,
vkfpos_filter.fusion.backends) and with the kernels compiled at once (VKFPOS_KERNELS=compiled, a cache of its
own), and a warm one on the cache that left; a warm `vkfpos run` over the demo frames written as PNG
files, against `predict` on the same frames in this process (after a warm-up: the networks, decoding and
preprocessing only), and the same `run` loading the cached kernels at once (VKFPOS_KERNELS=compiled)
rather than running its few sequence-steps in numpy; and the start of a bare `vkfpos run --help`
(interpreter, imports of the command line).
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

from vkfpos_filter import load_models, predict
from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence

VKFPOS = [sys.executable, "-m", "vkfpos_filter"]


def seconds(command, env=None, repeat=1):
    """The best wall time (s) of ``repeat`` runs of a command."""
    best = float("inf")
    for _ in range(repeat):
        began = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, env=env)
        best = min(best, time.perf_counter() - began)
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        auto = {k: v for k, v in os.environ.items() if k != "VKFPOS_KERNELS"}
        env = {**auto, "NUMBA_CACHE_DIR": str(scratch / "numba-cache")}
        demo = VKFPOS + ["demo", "--quiet", "--frames", str(args.frames), "--out"]
        cold = seconds(demo + [str(scratch / "cold")], {**auto, "NUMBA_CACHE_DIR": str(scratch / "cold-cache")})
        compiling = seconds(demo + [str(scratch / "compiling")], {**env, "VKFPOS_KERNELS": "compiled"})
        warm = seconds(demo + [str(scratch / "warm")], env, repeat=3)
        print("| `vkfpos demo` | seconds |\n|---|---:|")
        print(f"| cold (empty numba cache) | {cold:.1f} |\n| cold, compiling the kernels at once | {compiling:.1f} |")
        print(f"| warm | {warm:.1f} |\n| cold / warm | {cold / warm:.1f}x |")

        sequence = demo_sequence(args.frames, seed=2026, size=(128, 96))
        folder = scratch / "frames" / "rgb"
        folder.mkdir(parents=True)
        for i in range(len(sequence)):
            cv2.imwrite(str(folder / f"{i:06d}.png"), cv2.cvtColor(sequence.read_image(i), cv2.COLOR_RGB2BGR))
        run_frames = VKFPOS + ["run", "--models", str(DEMO_MODELS), str(folder), "-o", str(scratch / "run.tum")]
        run_frames.append("--quiet")
        run = seconds(run_frames, env, repeat=3)
        loading = seconds(run_frames, {**env, "VKFPOS_KERNELS": "compiled"}, repeat=3)
        bare = seconds(VKFPOS + ["run", "--help"], env, repeat=3)
        models = load_models(DEMO_MODELS, spinning=True)  # as `vkfpos run` loads them for recorded frames
        frames = open_dataset(folder)[0]
        predict(frames, models, progress=False)  # warm-up
        began = time.perf_counter()
        predict(frames, models, progress=False)
        in_process = time.perf_counter() - began
        print(f"\n| {args.frames} demo frames (PNG) | seconds |\n|---|---:|")
        print(f"| warm `vkfpos run` (whole process) | {run:.2f} |")
        print(f"| the same, loading the cached kernels at once | {loading:.2f} |")
        print(f"| `predict` in process | {in_process:.2f} |")
        print(f"| `vkfpos run --help` (start-up alone) | {bare:.2f} |\n| run / predict | {run / in_process:.1f}x |")


if __name__ == "__main__":
    main()
