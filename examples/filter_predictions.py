"""Filter and smooth a predictions file from Python.

Simulates APR/RPR predictions (with 3 % gross APR outliers) along a handheld
camera path, saves them in the predictions format, then loads, filters,
smooths and evaluates them. Run: python examples/filter_predictions.py [OUT_DIR]
"""

import sys
from pathlib import Path

from vkfpos_filter.data.predictions import load_predictions, save_predictions
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import write_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.methods import comparison, run_methods
from vkfpos_filter.evaluation.reports import paper_table


def main(out_dir="vkfpos-example"):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timestamps, poses = handheld_trajectory(900, seed=7)  # 30 s at 30 fps
    save_predictions(out / "predictions.npz", simulate_predictions(timestamps, poses, outlier_rate=0.03, seed=8))

    predictions = load_predictions(out / "predictions.npz")
    ground_truth = Trajectory(predictions.timestamps, predictions.gt_T)
    methods = run_methods(predictions)  # APR alone, RPR dead-reckoning, EKF, smoother
    write_trajectory(out / "ekf.tum", methods["ekf"])
    write_trajectory(out / "smoother.tum", methods["smoother"])
    print(paper_table(comparison(methods, ground_truth)))
    print(f"\nwrote {out / 'predictions.npz'}, {out / 'ekf.tum'} and {out / 'smoother.tum'}")


if __name__ == "__main__":
    main(*sys.argv[1:])
