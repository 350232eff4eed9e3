"""What limits the monocular RPR's window: the rotation the essential matrix finds over 10 frames of the demo
room at 128x96, from the Lucas-Kanade tracks the RPR uses against exact correspondences of the same corners.

Run: python benchmarks/monocular_window.py [--seeds 8401 8402 8403] [--steps 10] [--every 7]

For windows of ``--steps`` steps (frame w to frame w + steps, one every ``--every`` frames) of fresh
demo-room trajectories (`demo_sequence`), the corners of frame w are tracked into frame w + steps
(`vkfpos_filter.tracking.track_corners`, as `vkfpos_filter.monocular.window_bias` tracks them) and, apart,
projected there exactly through frame w's depth and the true motion, with white pixel noise of a few
sizes added. Each set of correspondences goes through the RPR's essential matrix (five-point RANSAC,
`cv2.recoverPose`, Gauss-Newton on the Sampson residuals: `vkfpos_filter.monocular.essential_rotation`);
the table gives, median over the windows, the angle (deg) between the rotation found and the true one,
and the tracks' pixel error against the exact projections. The rotation alone (the bearings' best
rotation) on the tracks is the last column: the turn the window's translation reads as, which the
essential matrix is there to measure. Windows with fewer than MIN_INLIERS tracks are left out. Seeds 8401
on were used for nothing else.
"""

import argparse

import cv2
import numpy as np

from vkfpos_filter import se3, so3
from vkfpos_filter.demo import demo_sequence
from vkfpos_filter.monocular import MIN_INLIERS, essential_rotation, rotation_from_bearings
from vkfpos_filter.tracking import gray, track_corners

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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[8401, 8402, 8403])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--every", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    header = ["tracks' pixel error"] + ["tracks"] + [f"exact + {s} px" for s in NOISE] + ["rotation alone, tracks"]
    print("| seed | windows | " + " | ".join(header) + " |")
    print("|---|---:|" + "---:|" * len(header))
    rows = []
    for seed in args.seeds:
        sequence = demo_sequence(300, seed)
        K, poses = sequence.intrinsics, sequence.poses
        pixel_error, errors = [], {key: [] for key in ("tracks", *NOISE, "alone")}
        for w in range(0, len(sequence) - args.steps, args.every):
            j = w + args.steps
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


if __name__ == "__main__":
    main()
