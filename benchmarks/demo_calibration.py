"""The demo RPR's variance factors: the filter with the RPR's variances times (T, R) against the APR alone.

Run: python benchmarks/demo_calibration.py [--models DIR]

On the selection trajectories of the demo room, the models' validation split (the 15 TestSplit sequences
of `vkfpos synth demo-data --scene demo --frames 150 --sequences 60 --seed 11 --size 128x96
--lighting 0.15 --noise 0.01`, rendered here) and the tuning trajectories ``demo_sequence(300, seed)``
for seeds 100-109: for each pair of factors on the RPR's translation and rotation variances (the APR's
as they are, noise fixed), the mean over the 25 trajectories of the worse of the two log ratios of the
filter's median errors to the APR alone's (negative: ahead of the APR in both), how many it beats in
both medians, and its largest ratios. The demo models before 0.2 (128x96) had their RPR head rescaled
by the pair that minimized the EKF's mean (``python -m vkfpos_models.rescale``); the shipped ones need no
rescaling (their variances are the training's NLL fit: `benchmarks/paper_system.py`).
"""

import argparse
import tempfile

from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import Augmentation, Scene, write_dataset
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.workflows.calibration import search_rpr_scale
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence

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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=DEMO_MODELS, help="model set (default: the shipped demo models)")
    args = parser.parse_args()
    predictions = selection(load_models(args.models))
    print(f"{len(predictions)} trajectories; the ten best pairs for each filter, and the models as they are:\n")
    print("| filter | RPR factors (T, R) | mean worse log ratio | both medians ahead | largest ratio (t, r) |")
    print("|---|---|---:|---:|---|")
    best = {}
    for name, smooth in (("EKF", False), ("smoother", True)):
        ranked = search_rpr_scale(predictions, translation=TRANSLATION_FACTORS, rotation=ROTATION_FACTORS,
                                  smooth=smooth)  # fmt: skip
        best[name] = ranked[0].rpr_scale
        for row in ranked[:10] + [row for row in ranked[10:] if row.rpr_scale == (1.0, 1.0)]:
            (t, r), (lt, lr) = row.rpr_scale, row.largest
            print(f"| {name} | {t:g}, {r:g} | {row.score:+.4f} | {row.ahead} of {len(predictions)} "
                  f"| {lt:.3f}, {lr:.3f} |")  # fmt: skip
    print(f"\nThe EKF's best: RPR variances times ({best['EKF'][0]:g}, {best['EKF'][1]:g}).")


if __name__ == "__main__":
    main()
