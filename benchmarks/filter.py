"""Speed and accuracy of the SE(3) filter and smoother.

Run: python benchmarks/filter.py [--data ../shared/data/trajectories] [--quick]

Speed, measured in one run so that the ratios are meaningful on a noisy machine:
- one EKF step (predict + update) of a single sequence against filterpy's
  ExtendedKalmanFilter on the same 6-D problem (a vector-space reference);
- the batched EKF (B sequences at once) per sequence-step, against the same filterpy
  step (the issue's 1.5 us target is 0.068x of the 22 us filterpy takes on this
  machine when it is quiet);
- smoothing 2000 frames with covariances;
- the filterpy-based UKF against the EKF.

Accuracy, on real ground-truth paths with simulated networks (APR and RPR noise
with honest variances, plus a share of gross APR outliers): median translation
and rotation errors of APR alone, RPR dead-reckoning, EKF and smoother.

Everything here runs the paper's filter (noise="fixed"); benchmarks/adaptive.py measures the learned
noise.
"""

import argparse
import time
from pathlib import Path

import numba
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.metrics import rotation_errors, translation_errors
from vkfpos_filter.fusion.sequences import dead_reckoning, single_shot
from vkfpos_filter.fusion.sequences import filter_sequence as _filter_sequence
from vkfpos_filter.fusion.sequences import smooth_sequence as _smooth_sequence


def filter_sequence(p, **changes):
    """The paper's filter (the networks' variances as given): what this benchmark measures."""
    return _filter_sequence(p, noise="fixed", **changes)


def smooth_sequence(p, **changes):
    return _smooth_sequence(p, noise="fixed", **changes)


DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajectories"


def best(f, repeat=3):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times)


def filterpy_step_time(steps=5000):
    ekf = ExtendedKalmanFilter(dim_x=6, dim_z=6)
    ekf.x, ekf.P, ekf.F = np.zeros((6, 1)), np.eye(6), np.eye(6)
    ekf.Q, ekf.R = 0.01 * np.eye(6), 0.1 * np.eye(6)
    z = np.ones((6, 1))

    def run():
        for _ in range(steps):
            ekf.predict()
            ekf.update(z, lambda x: np.eye(6), lambda x: x)

    return best(run) / steps


def speed(quick):
    n = 500 if quick else 2000
    t, T = handheld_trajectory(n, seed=1)
    p = simulate_predictions(t, T, seed=2)
    filter_sequence(p)  # warm up
    ours = best(lambda: filter_sequence(p)) / n
    theirs = filterpy_step_time(1000 if quick else 5000)
    rows = [("single-sequence EKF step", ours * 1e6, "filterpy ExtendedKalmanFilter step", theirs * 1e6)]
    B, steps = (200, 20) if quick else (1000, 50)
    batch = [simulate_predictions(*handheld_trajectory(steps, seed=b), seed=b) for b in range(B)]
    filter_sequence(batch[:2])  # warm up
    batched = best(lambda: filter_sequence(batch), repeat=7) / (B * steps)
    rows.append((f"batched EKF, B = {B}, per sequence-step", batched * 1e6, "filterpy EKF step", theirs * 1e6))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    one_thread = best(lambda: filter_sequence(batch), repeat=7) / (B * steps)
    numba.set_num_threads(threads)
    rows.append(
        (f"batched EKF, B = {B}, one thread, per sequence-step", one_thread * 1e6, f"{threads} threads", batched * 1e6)
    )
    smoothing = best(lambda: smooth_sequence(p), repeat=2)
    rows.append((f"smooth {n} frames (forward + backward, with covariances)", smoothing * 1e6, "", float("nan")))
    m = 300 if quick else 1000
    q = simulate_predictions(*handheld_trajectory(m, seed=3), seed=4)
    ukf = best(lambda: filter_sequence(q, estimator="ukf"), repeat=1) / m
    ekf = best(lambda: filter_sequence(q), repeat=2) / m
    rows.append(("UKF (filterpy) step", ukf * 1e6, "EKF step", ekf * 1e6))
    print("## Speed\n")
    print("| what | time (us) | reference | reference time (us) | ratio |")
    print("|---|---:|---|---:|---:|")
    for name, value, ref_name, ref in rows:
        ratio = f"{value / ref:.3f}x" if np.isfinite(ref) else ""
        ref_text = f"{ref:.1f}" if np.isfinite(ref) else ""
        print(f"| {name} | {value:.2f} | {ref_name} | {ref_text} | {ratio} |")
    ukf_err = np.median(translation_errors(filter_sequence(q, estimator="ukf").poses, q.gt_T))
    ekf_err = np.median(translation_errors(filter_sequence(q).poses, q.gt_T))
    print(f"\nUKF vs EKF median translation error on the same sequence: {ukf_err:.4f} m vs {ekf_err:.4f} m")


def real_paths(data, quick):
    """(name, timestamps, poses, apr sigma (m, rad), rpr sigma (m, rad)) for each real trajectory."""
    paths = [
        (
            "TUM fr1/xyz (handheld)",
            read_trajectory(data / "freiburg1_xyz-groundtruth.txt"),
            3,
            (0.15, 0.05),
            (0.005, 0.004),
        ),
        ("EuRoC V1_02 (drone)", read_trajectory(data / "V102_groundtruth.csv"), 7, (0.2, 0.05), (0.01, 0.005)),
        (
            "KITTI 00 (car)",
            read_trajectory(data / "KITTI_00_gt.txt", times=data / "KITTI_00_gt_times.txt"),
            1,
            (5.0, 0.04),
            (0.05, 0.002),
        ),
    ]
    for name, trajectory, step, apr, rpr in paths:
        n = len(trajectory.timestamps[::step])
        keep = slice(0, min(n, 600) * step if quick else None, step)
        yield name, trajectory.timestamps[keep], trajectory.poses[keep], apr, rpr


def accuracy(data, quick):
    print("\n## Accuracy on real paths (simulated networks)\n")
    print("Median translation (m) / rotation (deg) errors; APR on every frame.\n")
    print("| path | frames | outliers | APR alone | RPR dead-reckoning | EKF | EKF ungated | smoother |")
    print("|---|---:|---:|---|---|---|---|---|")
    for name, t, T, apr, rpr in real_paths(data, quick):
        for outliers in (0.0, 0.05):
            distance = (10 * apr[0], 25 * apr[0])
            p = simulate_predictions(
                t, T, apr_sigma=apr, rpr_sigma=rpr, outlier_rate=outliers, outlier_distance=distance, seed=5
            )
            cells = []
            for trajectory in (
                single_shot(p),
                dead_reckoning(p),
                filter_sequence(p),
                filter_sequence(p, gate=None),
                smooth_sequence(p),
            ):
                truth = T[p.apr_valid] if len(trajectory) < len(T) else T
                e_t = np.median(translation_errors(trajectory.poses, truth))
                e_r = np.median(rotation_errors(trajectory.poses, truth))
                cells.append(f"{e_t:.3f} / {e_r:.2f}")
            print(f"| {name} | {len(t)} | {100 * outliers:.0f} % | " + " | ".join(cells) + " |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder with the shared trajectories")
    parser.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    args = parser.parse_args()
    speed(args.quick)
    accuracy(args.data, args.quick)


if __name__ == "__main__":
    main()
