"""Your APR with relative poses from geometry: RGB-D frames to a filtered trajectory.

Renders a short RGB-D sequence of the demo room (images, exact depth, intrinsics), runs the shipped APR
on it, takes the relative poses from two-view geometry (vkfpos_filter.vision.odometry; without depth the
monocular one, vkfpos_filter.vision.monocular) instead of a network, and filters: the same as
``vkfpos run DATA --models DIR --rpr geometric``. A live loop would call
``Localizer(models, rpr="geometric", intrinsics=K).step(rgb, t, depth)`` frame by frame.
Run: python examples/geometric_rpr.py [OUT_DIR]
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from vkfpos_filter import filter_sequence, load_models, predict, single_shot
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.evaluation.metrics import translation_errors
from vkfpos_filter.vision.monocular import monocular_motion
from vkfpos_filter.vision.odometry import geometric_rpr, rgbd_motion
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence


def main(out_dir="vkfpos-example"):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sequence = demo_sequence(120, seed=31)  # any Sequence with depth and intrinsics (7-Scenes, TUM RGB-D, ...)
    rgb_0, rgb_1, K = sequence.read_image(0), sequence.read_image(1), sequence.intrinsics
    motion = rgbd_motion(rgb_0, sequence.read_depth(0), rgb_1, K, depth_j=sequence.read_depth(1))
    print(f"frame 0 -> 1: {motion.inliers} inliers, translation sigma {motion.cov.diagonal()[:3] ** 0.5} m")

    apr_only = predict(sequence, load_models(DEMO_MODELS), progress=False)  # your network's predictions
    pose, log_var, valid = geometric_rpr(sequence, progress=False)
    fused = dataclasses.replace(apr_only, rpr_pose=pose, rpr_log_var=log_var, rpr_valid=valid)
    save_predictions(out / "geometric.npz", fused)

    for name, trajectory in (("APR alone", single_shot(fused)), ("EKF, geometric RPR", filter_sequence(fused))):
        error = np.median(translation_errors(trajectory.poses, sequence.poses))  # every frame has an APR here
        print(f"{name}: median translation error {error:.3f} m")
    print(f"{int((~valid).sum())} of {len(valid)} steps missing (bridged); wrote {out / 'geometric.npz'}")

    one_camera = monocular_motion(rgb_0, rgb_1, K, dt=sequence.timestamps[1] - sequence.timestamps[0])  # no depth
    print(f"one camera, frame 0 -> 1: the rotation alone ({one_camera.model}), "
          f"{np.degrees(np.linalg.norm(one_camera.pose[3:])):.3f} deg; the translation is left to the APR")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
