"""The geometric RPR (vkfpos_filter.vision.odometry) on fresh demo-room trajectories: its accuracy, consistency and
speed, and what it gains the EKF and the smoother over the APR alone, against the learned RPR.

Each trajectory is rendered at the demo models' 128x96 with its exact depth
(`vkfpos_filter.workflows.demo.demo_sequence`);
the shipped APR runs on it, and the filter (the default: adaptive noise) runs once with the learned RPR
and once with the geometric one. Seeds 8001-8010 are fresh: no choice of the odometry (its settings, its
covariance factor, chosen on seeds 100-109) ever saw them.

    python benchmarks/odometry.py [--seeds 8001 ... 8010] [--frames 300] [--depth-noise 1.5e-3] [--monocular]
        [--depth-offset 0.025] [--path ../shared/data/trajectories/freiburg1_xyz-groundtruth.txt]
        [--true-motion 0.5 0.02]

``--path`` renders a real camera path in the demo room instead (`path_in_scene`: its first pose at the
room's centre, its motion its own), in consecutive windows of ``--frames`` frames at 30 Hz.

``--true-motion MM DEG`` puts in the geometric RPR's place the true motion with white noise of that many
millimetres and degrees an axis, and those variances: what an RPR that good and that honest gains this
APR, the ceiling of what any RPR can bring it (with ``--monocular``, the rotation alone: the translation
stays left to the motion prior, and MM is not used).
"""

import argparse
import dataclasses
import time

import numpy as np

from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.synthetic import Scene, path_in_scene, render_sequence, scene_trajectory
from vkfpos_filter.evaluation.metrics import rotation_errors, translation_errors
from vkfpos_filter.fusion.sequences import filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.vision.camera import Camera
from vkfpos_filter.vision.monocular import MONOCULAR_SPEED
from vkfpos_filter.vision.odometry import FrameOdometry, geometric_rpr
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence, rendered_sequence


def motion_errors(sequence, pose, log_var, valid, axes=slice(None)):
    """RMS translation (mm) and rotation (deg) of the valid motions, their mean NEES (per-axis, over the pose
    vector's ``axes``), and the RMS errors over the RMS of the true motions (translation, rotation; 1 is
    predicting no motion)."""
    true = se3.to_pose_vector(se3.inverse(sequence.poses[:-1]) @ sequence.poses[1:])
    e = se3.log(se3.inverse(se3.from_pose_vector(true[valid])) @ se3.from_pose_vector(pose[valid]))
    rms_t = 1e3 * np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))
    rms_r = np.degrees(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))
    nees = np.mean(np.sum(((pose[valid] - true[valid]) ** 2 / np.exp(log_var[valid]))[:, axes], axis=1))
    step = se3.log(se3.from_pose_vector(true[valid]))
    ratio = (rms_t / (1e3 * np.sqrt(np.mean(np.sum(step[:, :3] ** 2, axis=1)))),
             rms_r / np.degrees(np.sqrt(np.mean(np.sum(step[:, 3:] ** 2, axis=1)))))  # fmt: skip
    return rms_t, rms_r, nees, ratio


def true_motion(sequence, sigma, rng, rotation_only=False):
    """The true motions (N - 1, 6) with white noise of ``sigma`` (metres, radians an axis; both > 0), their
    log-variances and validity; with ``rotation_only`` the translation is the monocular RPR's (zero, left to
    the motion prior), so only the rotation is the truth's."""
    true = se3.to_pose_vector(se3.inverse(sequence.poses[:-1]) @ sequence.poses[1:])
    sd = np.repeat(sigma, 3)
    pose, log_var = true + rng.standard_normal(true.shape) * sd, np.tile(2 * np.log(sd), (len(true), 1))
    if rotation_only:  # the monocular RPR's translation: zero, at the prior's speed
        pose[:, :3], log_var[:, :3] = 0.0, 2 * np.log(MONOCULAR_SPEED * np.diff(sequence.timestamps))[:, None]
    return pose, log_var, np.ones(len(true), bool)


def medians(trajectory, gt):
    return np.median(translation_errors(trajectory.poses, gt)), np.median(rotation_errors(trajectory.poses, gt))


def speed(width, height, pairs=40, monocular=False):
    """Pairs a second of the geometric RPR frame by frame (`FrameOdometry`: rgbd_motion, or monocular_motion
    with its window) at a size (the demo room, one trajectory)."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, pairs + 1, 5)
    images = list(render_sequence(scene, poses, width, height))
    depths = [None if monocular else scene.depth(T, width, height) for T in poses]
    odometry = FrameOdometry(Camera(Scene.opencv_intrinsics(width, height), None))
    odometry.step(images[0], depths[0], 0.0)
    began = time.perf_counter()
    for k in range(1, pairs + 1):
        odometry.step(images[k], depths[k], 1 / 30)
    return pairs / (time.perf_counter() - began)


def path_windows(path, frames, depth_noise, depth_offset, rate=30.0):
    """Consecutive windows of ``frames`` frames of a real path at ``rate`` Hz (the poses nearest those
    times), each rendered in the demo room from its own first pose at the centre: (label, Sequence)."""
    trajectory = read_trajectory(path)
    t = trajectory.timestamps
    nearest = np.unique(np.searchsorted(t, np.arange(t[0], t[-1], 1 / rate)).clip(0, len(t) - 1))
    windows = []
    for lo in range(0, len(nearest) - frames + 1, frames):
        index = nearest[lo : lo + frames]
        label = f"frames {lo}-{lo + frames - 1}"
        poses = path_in_scene(Scene.demo(), trajectory.poses[index], f"{path} ({label})")
        windows.append((label, rendered_sequence(label, t[index] - t[index[0]], poses, depth_noise=depth_noise,
                                                 depth_offset=depth_offset)))  # fmt: skip
    return windows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(8001, 8011)))
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument(
        "--depth-noise", type=float, default=0.0, help="Kinect-like depth c (sigma_z = c z^2); 0: exact"
    )
    parser.add_argument("--monocular", action="store_true", help="no depth: the monocular RPR (NEES of its rotation)")
    parser.add_argument(
        "--depth-offset", type=float, default=0.0, help="the depth camera this far (m) along x, unregistered"
    )
    parser.add_argument("--path", help="a real camera path (TUM, EuRoC, ...) rendered in the room, in windows")
    parser.add_argument(
        "--true-motion", type=float, nargs=2, metavar=("MM", "DEG"), help="the true motion, this noise an axis"
    )
    args = parser.parse_args()
    models = load_models(DEMO_MODELS, spinning=True)
    print(f"| {'window' if args.path else 'seed'} | geometric RPR RMS (mm / deg; of the motion t, r) | its NEES | "
          "learned RPR RMS (mm / deg; of the motion) | APR alone (m / deg) | "
          "EKF/APR learned RPR | EKF/APR geometric | smoother/APR geometric | bridged |")  # fmt: skip
    print("|---|---|---:|---|---|---|---|---|---:|")
    rows = []
    if args.path:
        sequences = path_windows(args.path, args.frames, args.depth_noise, args.depth_offset)
    else:
        sequences = ((seed, demo_sequence(args.frames, seed, depth_noise=args.depth_noise,
                                          depth_offset=args.depth_offset)) for seed in args.seeds)  # fmt: skip
    rng = np.random.default_rng(2026)  # the --true-motion noise
    for seed, sequence in sequences:
        if args.monocular:
            sequence = dataclasses.replace(sequence, _depth_reader=None)
        learned = predict(sequence, models, progress=False)
        if args.true_motion:
            sigma = (args.true_motion[0] * 1e-3, np.radians(args.true_motion[1]))
            pose, log_var, valid = true_motion(sequence, sigma, rng, args.monocular)
        else:
            pose, log_var, valid = geometric_rpr(sequence, progress=False)
        geometric = dataclasses.replace(learned, rpr_pose=pose, rpr_log_var=log_var, rpr_valid=valid)
        gt = sequence.poses
        apr = medians(single_shot(learned), gt)
        ekf_learned = medians(filter_sequence(learned), gt)
        ekf = medians(filter_sequence(geometric), gt)
        smoother = medians(smooth_sequence(geometric), gt)
        g_t, g_r, g_nees, g_ratio = motion_errors(
            sequence, pose, log_var, valid, slice(3, 6) if args.monocular else slice(None)
        )
        l_t, l_r, _, l_ratio = motion_errors(sequence, learned.rpr_pose, learned.rpr_log_var, np.ones(len(valid), bool))
        ratios = [np.divide(x, apr) for x in (ekf_learned, ekf, smoother)]
        rows.append((g_t, g_r, g_nees, g_ratio, l_ratio, *ratios))
        cells = [f"{g_t:.2f} / {g_r:.3f} ({g_ratio[0]:.2f}, {g_ratio[1]:.2f})", f"{g_nees:.1f}"]
        cells += [f"{l_t:.2f} / {l_r:.3f} ({l_ratio[0]:.2f}, {l_ratio[1]:.2f})", f"{apr[0]:.3f} / {apr[1]:.2f}"]
        cells += [f"{r[0]:.2f} / {r[1]:.2f}" for r in ratios] + [str(int((~valid).sum()))]
        print(f"| {seed} | " + " | ".join(cells) + " |")
    g_t, g_r, nees, g_ratio, l_ratio, ekf_learned, ekf, smoother = (np.array(x) for x in zip(*rows, strict=True))
    ahead = int(np.sum((ekf[:, 0] < 1) & (ekf[:, 1] < 1)))
    print(f"\nmedian over the {len(rows)}: geometric RPR {np.median(g_t):.2f} mm / {np.median(g_r):.3f} deg a frame "
          f"(NEES {nees.min():.1f}-{nees.max():.1f}; of the motion {np.median(g_ratio[:, 0]):.2f}, "
          f"{np.median(g_ratio[:, 1]):.2f}, the learned RPR's {np.median(l_ratio[:, 0]):.2f}, "
          f"{np.median(l_ratio[:, 1]):.2f}); EKF/APR {np.median(ekf[:, 0]):.2f} / {np.median(ekf[:, 1]):.2f} "
          f"(learned RPR: {np.median(ekf_learned[:, 0]):.2f} / {np.median(ekf_learned[:, 1]):.2f}), smoother/APR "
          f"{np.median(smoother[:, 0]):.2f} / {np.median(smoother[:, 1]):.2f}; EKF ahead of the APR in both medians "
          f"on {ahead} of {len(rows)}")  # fmt: skip
    rotation_ahead = int(np.sum(ekf[:, 1] < 1))
    print(f"EKF's rotation ahead of the APR's on {rotation_ahead} of {len(rows)}")
    mono = args.monocular
    if not args.true_motion:
        print(f"speed: {speed(128, 96, monocular=mono):.0f} pairs/s at 128x96, "
              f"{speed(640, 480, monocular=mono):.0f} pairs/s at 640x480")  # fmt: skip


if __name__ == "__main__":
    main()
