"""Record a run for the Rerun viewer (the [viewer] extra): a recorded sequence with every method against
the ground truth, then the live Localizer's steps; open either with `vkfpos view FILE.rrd` (or `rerun`).

Run: python examples/rerun_recording.py [OUT_DIR]
"""

import sys
from pathlib import Path

from vkfpos_filter import Localizer, load_models
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.evaluation.methods import run_methods
from vkfpos_filter.evaluation.recording import Recorder, record_sequence
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence, demo_view


def main(out_dir="vkfpos-example-rerun"):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models = load_models(DEMO_MODELS)
    size, textures = demo_view()  # the demo room as the shipped models know it
    sequence = demo_sequence(120, seed=91, size=size, textures=textures)

    # a recorded sequence: the APR, the RPR chain, the EKF and the smoother against the ground truth
    predictions = predict(sequence, models, progress=False)
    trajectories = run_methods(predictions)  # keys single_shot, rpr_only, ekf, smoother
    truth = Trajectory(sequence.timestamps, sequence.poses)
    with Recorder(out / "sequence.rrd") as recorder:
        record_sequence(recorder, trajectories, truth=truth, sequence=sequence)
    print(f"wrote {out / 'sequence.rrd'} ({(out / 'sequence.rrd').stat().st_size / 1e6:.1f} MB)")

    # the live loop: the Localizer logs each step (image, pose, 2-sigma ellipsoid, NIS, gate)
    with Recorder(out / "live.rrd") as recorder:
        localizer = Localizer(models, lag=10, recorder=recorder)
        for i in range(len(sequence)):
            localizer.step(sequence.read_image(i), sequence.timestamps[i])
    print(f"wrote {out / 'live.rrd'}; open it with: vkfpos view {out / 'live.rrd'}")


if __name__ == "__main__":
    main(*sys.argv[1:])
