"""What limits the monocular RPR's window: the rotation the essential matrix finds over 10 frames of the demo
room at 128x96, from the Lucas-Kanade tracks the RPR uses against exact correspondences of the same corners.

Run: python benchmarks/monocular_window.py [--seeds 8401 8402 8403] [--steps 10] [--every 7] [--drift]

For windows of ``--steps`` steps (frame w to frame w + steps, one every ``--every`` frames) of fresh
demo-room trajectories (`demo_sequence`), the corners of frame w are tracked into frame w + steps
(`vkfpos_filter.vision.tracking.track_corners`, as `vkfpos_filter.vision.monocular.window_bias` tracks them) and, apart,
projected there exactly through frame w's depth and the true motion, with white pixel noise of a few
sizes added. Each set of correspondences goes through the RPR's essential matrix (five-point RANSAC,
`cv2.recoverPose`, Gauss-Newton on the Sampson residuals: `vkfpos_filter.vision.monocular.essential_rotation`);
the table gives, median over the windows, the angle (deg) between the rotation found and the true one,
and the tracks' pixel error against the exact projections. The rotation alone (the bearings' best
rotation) on the tracks is the last column: the turn the window's translation reads as, which the
essential matrix is there to measure. Windows with fewer than MIN_INLIERS tracks are left out. Seeds 8401
on were used for nothing else.

``--drift``: how the monocular RPR's rotation errors add up instead (`geometric_rpr` on the same frames
without depth): the RMS error (deg) of its rotations chained over 1, 30 and 100 steps (a chain starting
every third of its length), beside what white errors of its one-step RMS would add up to, ``sqrt(L)``
times it.
"""

import argparse
import dataclasses

import cv2
import numpy as np

from vkfpos_filter.lie import se3, so3
from vkfpos_filter.vision.monocular import MIN_INLIERS, essential_rotation, rotation_from_bearings
from vkfpos_filter.vision.odometry import geometric_rpr
from vkfpos_filter.vision.tracking import gray, track_corners
from vkfpos_filter.workflows.demo import demo_sequence

NOISE = (0.0, 0.05, 0.1, 0.2, 0.3)  # pixels


def angle(R_true, R):
    return np.degrees(np.linalg.norm(so3.log(R_true.T @ R)))


def exact_projections(u_i, depth_i, U, K):
    """Pixels (n, 2) of frame i's corners u_i seen from frame j (``U = T_i^-1 T_j``) through frame i's depth
    (bilinear), and which of them have one."""
    z = cv2.remap(depth_i.astype(np.float32), u_i[:, :1].astype(np.float32), u_i[:, 1:].astype(np.float32),
                  cv2.INTER_LINEAR)[:, 0]  # fmt: skip
    X = np.column_stack((u_i, np.ones(len(u_i)))) @ np.linalg.inv(K).T * z[:, None]
    Y = (X - U[:3, 3]) @ U[:3, :3]  # R^T (X - t): frame j's coordinates
    y = Y @ K.T
    return y[:, :2] / y[:, 2:], np.isfinite(z) & (z > 0)


def window_table(seeds, steps, every):
    """The window's rotation errors, a row a seed and their median (module notes)."""
    rng = np.random.default_rng(0)
    header = ["tracks' pixel error"] + ["tracks"] + [f"exact + {s} px" for s in NOISE] + ["rotation alone, tracks"]
    print("| seed | windows | " + " | ".join(header) + " |")
    print("|---|---:|" + "---:|" * len(header))
    rows = []
    for seed in seeds:
        sequence = demo_sequence(300, seed)
        K, poses = sequence.intrinsics, sequence.poses
        pixel_error, errors = [], {key: [] for key in ("tracks", *NOISE, "alone")}
        for w in range(0, len(sequence) - steps, every):
            j = w + steps
            U = se3.inverse(poses[w]) @ poses[j]
            u_i, u_j = track_corners(gray(sequence.read_image(w)), gray(sequence.read_image(j)))
            if len(u_i) < MIN_INLIERS:  # the window's view changed too much: nothing to fit
                continue
            exact, ok = exact_projections(u_i, sequence.read_depth(w), U, K)
            pixel_error.append(np.median(np.linalg.norm(u_j[ok] - exact[ok], axis=1)))
            for key, (a, b) in [("tracks", (u_i, u_j))] + [
                (s, (u_i[ok], exact[ok] + rng.normal(0.0, s, exact[ok].shape))) for s in NOISE
            ]:
                fit = essential_rotation(a.astype(np.float64), b.astype(np.float64), K)
                if fit is not None:
                    errors[key].append(angle(U[:3, :3], fit[0]))
            n_i, n_j = (np.column_stack((u, np.ones(len(u)))) @ np.linalg.inv(K).T for u in (u_i, u_j))
            n_i, n_j = (n / np.linalg.norm(n, axis=1, keepdims=True) for n in (n_i, n_j))
            errors["alone"].append(angle(U[:3, :3], rotation_from_bearings(n_i, n_j)))
        row = [float(np.median(pixel_error))] + [float(np.median(errors[key])) for key in errors]
        rows.append(row)
        print(f"| {seed} | {len(pixel_error)} | {row[0]:.2f} px | " + " | ".join(f"{x:.2f}" for x in row[1:]) + " |")
    median = np.median(rows, axis=0)
    print(f"| median | | {median[0]:.2f} px | " + " | ".join(f"{x:.2f}" for x in median[1:]) + " |")


def chained_error(R_true, R, length):
    """RMS (deg) of the error of rotations (N, 3, 3) chained over ``length`` steps against the true ones."""
    starts = range(0, len(R) - length, max(1, length // 3))
    return np.sqrt(np.mean([angle(R_true[k].T @ R_true[k + length], R[k].T @ R[k + length]) ** 2 for k in starts]))


def drift_table(seeds):
    """The monocular RPR's rotation chained over 1, 30 and 100 steps, a row a seed and their median."""
    print("| seed | 1 step | 30 steps | 100 steps | white, 30 steps | white, 100 steps |")
    print("|---|---:|---:|---:|---:|---:|")
    rows = []
    for seed in seeds:
        sequence = dataclasses.replace(demo_sequence(300, seed), _depth_reader=None)
        pose, _, valid = geometric_rpr(sequence, progress=False)
        R = [np.eye(3)]  # frame k's rotation from frame 0's, the steps chained (a missing one taken as none)
        for p, ok in zip(pose, valid, strict=True):
            R.append(R[-1] @ so3.exp(p[3:]) if ok else R[-1])
        R = np.array(R)
        row = [chained_error(sequence.poses[:, :3, :3], R, L) for L in (1, 30, 100)]
        row += [row[0] * np.sqrt(30), row[0] * np.sqrt(100)]
        rows.append(row)
        print(f"| {seed} | " + " | ".join(f"{x:.2f}" for x in row) + " |")
    print("| median | " + " | ".join(f"{x:.2f}" for x in np.median(rows, axis=0)) + " |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[8401, 8402, 8403])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--every", type=int, default=7)
    parser.add_argument("--drift", action="store_true", help="the monocular RPR's rotation chained over steps")
    args = parser.parse_args()
    if args.drift:
        drift_table(args.seeds)
    else:
        window_table(args.seeds, args.steps, args.every)


if __name__ == "__main__":
    main()
