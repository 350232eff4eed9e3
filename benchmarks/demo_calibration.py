"""The demo RPR's variance factors: the filter with the RPR's variances times (T, R) against the APR alone.

Run: python benchmarks/demo_calibration.py [--models DIR]

On the selection trajectories of the demo room, the models' validation split (the 15 TestSplit sequences
of `vkfpos synth demo-data --scene demo --frames 150 --sequences 60 --seed 11 --size 128x96
--lighting 0.15 --noise 0.01`, rendered here) and the tuning trajectories ``demo_sequence(300, seed)``
for seeds 100-109: for each pair of factors on the RPR's translation and rotation variances (the APR's
as they are, noise fixed), the mean over the 25 trajectories of the worse of the two log ratios of the
filter's median errors to the APR alone's (negative: ahead of the APR in both), how many it beats in
both medians, and its largest ratios. The shipped RPR head was rescaled by the pair that minimizes the
EKF's mean (``python -m vkfpos_models.rescale``); its fresh trajectories (7001-7010) are in
`benchmarks/adaptive.py --part demo`, which no choice here saw.
"""

import argparse
import itertools
import tempfile

import numpy as np

from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import Augmentation, Scene, write_dataset
from vkfpos_filter.demo import DEMO_MODELS, demo_sequence
from vkfpos_filter.fusion import filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.metrics import rotation_errors, translation_errors
from vkfpos_filter.onnx_models import load_models
from vkfpos_filter.pipeline import predict

TUNING_SEEDS = tuple(range(100, 110))
#: Factors on the RPR's translation and rotation variances.
TRANSLATION_FACTORS = (1, 10, 30, 100, 300, 1000, 3000, 10000)
ROTATION_FACTORS = (1, 2, 3, 6, 10, 20)


def selection(models):
    """Predictions on the validation split and the tuning trajectories."""
    with tempfile.TemporaryDirectory() as scratch:
        write_dataset(scratch, frames=150, sequences=60, seed=11, size=(128, 96), scene=Scene.demo(),
                      augmentation=Augmentation(lighting=0.15, noise=0.01), progress=False)  # fmt: skip
        sequences = list(open_dataset(scratch, split="test"))
        sequences += [demo_sequence(300, seed, (128, 96)) for seed in TUNING_SEEDS]
        return [predict(sequence, models, progress=False) for sequence in sequences]


def _medians(trajectory, T):
    return np.median(translation_errors(trajectory.poses, T)), np.median(rotation_errors(trajectory.poses, T))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=DEMO_MODELS, help="model set (default: the shipped demo models)")
    args = parser.parse_args()
    predictions = selection(load_models(args.models))
    apr = [_medians(single_shot(p), p.gt_T) for p in predictions]
    rows = []
    for t, r in itertools.product(TRANSLATION_FACTORS, ROTATION_FACTORS):
        for name, run in (("EKF", filter_sequence), ("smoother", smooth_sequence)):
            ratios = np.log([np.divide(_medians(run(p, noise="fixed", rpr_scale=(t, r)), p.gt_T), a)
                             for p, a in zip(predictions, apr, strict=True)])  # fmt: skip
            worse = ratios.max(axis=1)
            rows.append((name, t, r, worse.mean(), int(np.sum(worse < 0)), *np.exp(ratios.max(axis=0))))
    print(f"{len(predictions)} trajectories; the ten best pairs for each filter, and the models as they are:\n")
    print("| filter | RPR factors (T, R) | mean worse log ratio | both medians ahead | largest ratio (t, r) |")
    print("|---|---|---:|---:|---|")
    for name in ("EKF", "smoother"):
        ranked = sorted((row for row in rows if row[0] == name), key=lambda row: row[3])
        for row in ranked[:10] + [row for row in ranked[10:] if row[1:3] == (1, 1)]:
            print(f"| {name} | {row[1]:g}, {row[2]:g} | {row[3]:+.4f} | {row[4]} of {len(predictions)} "
                  f"| {row[5]:.3f}, {row[6]:.3f} |")  # fmt: skip
    best = min((row for row in rows if row[0] == "EKF"), key=lambda row: row[3])
    print(f"\nThe EKF's best: RPR variances times ({best[1]:g}, {best[2]:g}).")


if __name__ == "__main__":
    main()
