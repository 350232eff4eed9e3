"""Rendering speed of the synthetic scene.

Run: python benchmarks/synth.py [--frames 120]
Frames per second of Scene.render alone and of `vkfpos synth` (render + PNG + pose files).
Targets: >= 100 frames/s at 160x120 and >= 25 frames/s at 341x256 on 2 cores.
"""

import argparse
import tempfile
import time

from vkfpos_filter.datasets.synthetic import Scene, scene_trajectory, write_dataset


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    args = parser.parse_args()
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, args.frames, seed=0)
    print("| size | render only (frames/s) | render + write (frames/s) | target (frames/s) |")
    print("|---|---:|---:|---:|")
    for (width, height), target in (((160, 120), 100), ((341, 256), 25)):
        scene.render(poses[0], width, height)
        start = time.perf_counter()
        for T in poses:
            scene.render(T, width, height)
        render_fps = args.frames / (time.perf_counter() - start)
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            write_dataset(folder, frames=args.frames, sequences=1, size=(width, height), scene=scene, progress=False)
            write_fps = args.frames / (time.perf_counter() - start)
        print(f"| {width}x{height} | {render_fps:.0f} | {write_fps:.0f} | {target} |")


if __name__ == "__main__":
    main()
