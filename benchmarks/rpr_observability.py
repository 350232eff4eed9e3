"""How much of a frame's motion two images of the demo room show: the ceiling of any two-frame RPR.

Run: python benchmarks/rpr_observability.py [--trajectories 4] [--frames 100]

Handheld trajectories of the demo room (`scene_trajectory`, seeds 530 on; used for nothing else) are
rendered at the demo's 128x96 and at two and four times that size. For each pair of consecutive frames
the motion ``T_{k-1}^-1 T_k`` is recovered by least squares from the instantaneous motion field,
``x' = (x t_z - t_x) / Z + x y w_x - (1 + x^2) w_y + y w_z`` and
``y' = (y t_z - t_y) / Z + (1 + y^2) w_x - x y w_y - x w_z`` on normalized image coordinates, given the
exact depth ``Z`` of every pixel (ray cast) and either the exact image motion (a check of the model) or
OpenCV's DIS optical flow (the image motion an estimator can measure). The ratio is the RMS error of the
recovered translation (rotation) over the RMS of the true one, as `src/vkfpos_filter/demo_models/README.md` reports the
RPR's: 1 is predicting no motion. A network sees less than this: it has no exact depth. The shipped
demo RPR's own ratio on the same 128x96 frames is the last line.
"""

import argparse

import cv2
import numpy as np

from vkfpos_filter import load_models, predict
from vkfpos_filter.datasets import Sequence
from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory
from vkfpos_filter.lie import se3
from vkfpos_filter.workflows.demo import DEMO_MODELS

SIZES = ((128, 96), (256, 192), (512, 384))
FIRST_SEED = 530
STRIDE = {128: 1, 256: 2, 512: 4}  # pixels used for the least squares: every STRIDE-th in each direction


def motion_rows(x, y, inverse_depth):
    """Rows of the motion field for (t, w): (2 n, 6), the x' rows over the y' rows."""
    zero = np.zeros_like(x)
    xs = np.stack((-inverse_depth, zero, x * inverse_depth, x * y, -(1.0 + x * x), y), axis=1)
    ys = np.stack((zero, -inverse_depth, y * inverse_depth, 1.0 + y * y, -x * y, -x), axis=1)
    return np.concatenate((xs, ys))


def ratio(true, estimated):
    """RMS error over RMS truth, translation and rotation blocks."""
    return [float(np.sqrt(((estimated[:, b] - true[:, b]) ** 2).sum() / (true[:, b] ** 2).sum()))
            for b in (slice(0, 3), slice(3, 6))]  # fmt: skip


def measure(scene, size, trajectories, frames):
    width, height = size
    K = Scene.intrinsics(width, height)
    f = K[0, 0]
    s = STRIDE[width]
    v, u = np.mgrid[0:height:s, 0:width:s] + 0.5
    x, y = ((u - K[0, 2]) / f).ravel(), ((v - K[1, 2]) / f).ravel()
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    true, exact, measured, flow_rms, flow_error = [], [], [], [], []
    for seed in range(FIRST_SEED, FIRST_SEED + trajectories):
        _, poses = scene_trajectory(scene, frames, seed)
        grey = [cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in render_sequence(scene, poses, width, height)]
        for k in range(1, frames):
            depth = scene.trace(poses[k - 1], width, height)[0].reshape(height, width)[::s, ::s].ravel()
            points = np.stack((x * depth, y * depth, depth))  # frame k-1, at the pixels used
            seen = np.linalg.inv(poses[k]) @ poses[k - 1]
            q = seen[:3, :3] @ points + seen[:3, 3:]
            true_flow = np.concatenate((q[0] / q[2] - x, q[1] / q[2] - y))  # normalized coordinates
            dis_flow = dis.calc(grey[k - 1], grey[k], None)[::s, ::s].reshape(-1, 2) / f
            rows = motion_rows(x, y, 1.0 / depth)
            relative = np.linalg.inv(poses[k - 1]) @ poses[k]
            true.append(np.r_[relative[:3, 3], se3.log(relative)[3:]])
            exact.append(np.linalg.lstsq(rows, true_flow, rcond=None)[0])
            measured.append(np.linalg.lstsq(rows, dis_flow.T.ravel(), rcond=None)[0])
            flow_rms.append(np.sqrt(np.mean(true_flow**2)) * f)
            flow_error.append(np.sqrt(np.mean((dis_flow.T.ravel() - true_flow) ** 2)) * f)
    true = np.array(true)
    return {
        "motion": (1e3 * np.sqrt(np.mean(true[:, :3] ** 2)), 1e3 * np.sqrt(np.mean(true[:, 3:] ** 2))),
        "flow": (float(np.sqrt(np.mean(np.square(flow_rms)))), float(np.sqrt(np.mean(np.square(flow_error))))),
        "exact": ratio(true, np.array(exact)),
        "measured": ratio(true, np.array(measured)),
    }


def shipped_rpr(scene, trajectories, frames):
    """The demo RPR's ratio (t, r) on the 128x96 frames of the same trajectories."""
    models = load_models(DEMO_MODELS)
    true, predicted = [], []
    for seed in range(FIRST_SEED, FIRST_SEED + trajectories):
        timestamps, poses = scene_trajectory(scene, frames, seed)
        images = list(render_sequence(scene, poses, 128, 96))
        p = predict(Sequence(f"seed{seed}", timestamps, poses, None, _reader=images.__getitem__), models,
                    progress=False)  # fmt: skip
        relative = np.linalg.inv(poses[:-1]) @ poses[1:]
        true.append(np.concatenate((relative[:, :3, 3], se3.log(relative)[:, 3:]), axis=1))
        predicted.append(p.rpr_pose)
    return ratio(np.concatenate(true), np.concatenate(predicted))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=4)
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    scene = Scene.demo()
    print(f"{args.trajectories} trajectories x {args.frames} frames, seeds {FIRST_SEED} on")
    print("\n| image | motion a frame (mm, mrad, RMS) | image motion (px, RMS) | DIS flow error (px, RMS) "
          "| ratio, exact flow (t, r) | ratio, DIS flow (t, r) |\n|---|---|---:|---:|---|---|")  # fmt: skip
    for size in SIZES:
        m = measure(scene, size, args.trajectories, args.frames)
        print(f"| {size[0]}x{size[1]} | {m['motion'][0]:.1f}, {m['motion'][1]:.1f} | {m['flow'][0]:.2f} "
              f"| {m['flow'][1]:.2f} | {m['exact'][0]:.2f}, {m['exact'][1]:.2f} "
              f"| {m['measured'][0]:.2f}, {m['measured'][1]:.2f} |", flush=True)  # fmt: skip
    t, r = shipped_rpr(scene, args.trajectories, args.frames)
    print(f"\nThe shipped demo RPR on the 128x96 frames: ratio {t:.2f} (translation), {r:.2f} (rotation)")


if __name__ == "__main__":
    main()
