"""Run the ONNX pipeline on a folder of images from Python.

Renders a short sequence of the demo scene into a folder of PNG files (standing
in for your camera's images), loads the shipped demo models and localizes the
images with the EKF. Run: python examples/onnx_pipeline.py [OUT_DIR]
"""

import sys
from pathlib import Path

import cv2

from vkfpos_filter.data.trajectory_io import write_trajectory
from vkfpos_filter.localization.pipeline import localize
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence


def main(out_dir="vkfpos-example-onnx"):
    folder = Path(out_dir) / "images"
    folder.mkdir(parents=True, exist_ok=True)
    sequence = demo_sequence(frames=60, seed=7)
    for i in range(len(sequence)):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(sequence.read_image(i), cv2.COLOR_RGB2BGR))

    models = load_models(DEMO_MODELS)  # encoder.onnx, apr_head.onnx, rpr_head.onnx with their metadata
    images = sorted(folder.glob("*.png"))
    trajectory, predictions = localize(images, models, mode="filter", progress=False)
    write_trajectory(Path(out_dir) / "trajectory.tum", trajectory)
    print(f"{len(images)} images, encoder run once per frame; APR updates accepted: {trajectory.accepted.sum()}")
    print("first pose T_wc:\n", trajectory.poses[0].round(3))
    print(f"wrote {Path(out_dir) / 'trajectory.tum'}")


if __name__ == "__main__":
    main(*sys.argv[1:])
