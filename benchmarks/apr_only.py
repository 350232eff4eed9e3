"""An APR alone (no RPR): the constant-velocity prior against the APR, on real paths.

Run: python benchmarks/apr_only.py [--data ../shared/data/trajectories] [--frames N]

Real ground-truth paths (TUM fr1/xyz handheld at 30 Hz, EuRoC V1_02 drone at 20 Hz, KITTI 00 car at
10 Hz) with a simulated APR: heteroscedastic noise (per-frame sigma exp(z), z ~ N(0, 1), around
0.15 m / 0.05 rad; the car 1 m / 0.02 rad), 2 % gross errors, its variances reported honestly
("given") or not at all (a pose-only network, the noise learned from the wide prior). Median
translation and rotation error of the causal filter and of the smoother over the APR alone's, and
their mean NEES. Nothing here was tuned: the defaults (acceleration densities 1 m^2/s^3, 1 rad^2/s^3)
were set before these paths were run, and the seeds were used for nothing else.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.simulation import simulate_predictions
from vkfpos_filter.evaluation.metrics import nees, rotation_errors, translation_errors
from vkfpos_filter.fusion.sequences import filter_sequence, single_shot, smooth_sequence

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajectories"
SEEDS = (201, 202, 203)


def paths(data, frames):
    """(name, timestamps, poses, APR sigmas) of the real paths, each cut to ``frames``."""
    tum = read_trajectory(data / "freiburg1_xyz-groundtruth.txt")
    euroc = read_trajectory(data / "V102_groundtruth.csv")
    kitti = read_trajectory(data / "KITTI_00_gt.txt", times=data / "KITTI_00_gt_times.txt")
    yield "TUM fr1/xyz (30 Hz)", tum.timestamps[:frames], tum.poses[:frames], (0.15, 0.05)
    every = 10  # EuRoC's ground truth is 200 Hz: frames at 20 Hz
    yield "EuRoC V1_02 (20 Hz)", euroc.timestamps[::every][:frames], euroc.poses[::every][:frames], (0.15, 0.05)
    yield "KITTI 00 (10 Hz)", kitti.timestamps[:frames], kitti.poses[:frames], (1.0, 0.02)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--frames", type=int, default=1000)
    args = parser.parse_args()
    print("| path | APR variances | noise | filter / APR (t, r) | smoother / APR (t, r) | NEES filter, smoother | s |")
    print("|---|---|---|---|---|---|---:|")
    for name, t, T, sigma in paths(args.data, args.frames):
        rows = {}
        for seed in SEEDS:
            p = simulate_predictions(t, T, apr_sigma=sigma, heteroscedastic=1.0, outlier_rate=0.02, seed=seed)
            p = dataclasses.replace(p, rpr_pose=None, rpr_log_var=None)
            apr = single_shot(p)
            base = (np.median(translation_errors(apr.poses, T)), np.median(rotation_errors(apr.poses, T)))
            for reported, noise in (("given", "fixed"), ("given", "adaptive"), ("none", "adaptive")):
                q = p if reported == "given" else dataclasses.replace(p, apr_log_var=None)
                start = time.perf_counter()
                f, s = filter_sequence(q, noise=noise), smooth_sequence(q, noise=noise)
                seconds = time.perf_counter() - start
                ratios = [np.median(translation_errors(x.poses, T)) / base[0] for x in (f, s)] + [
                    np.median(rotation_errors(x.poses, T)) / base[1] for x in (f, s)
                ]
                consistency = [np.mean(nees(x.poses, x.covs, T)) for x in (f, s)]
                rows.setdefault((reported, noise), []).append(ratios + consistency + [seconds])
        for (reported, noise), values in rows.items():
            m = np.mean(values, axis=0)
            print(
                f"| {name} | {reported} | {noise} | {m[0]:.2f}, {m[2]:.2f} | {m[1]:.2f}, {m[3]:.2f} | "
                f"{m[4]:.1f}, {m[5]:.1f} | {m[6]:.1f} |"
            )


if __name__ == "__main__":
    main()
