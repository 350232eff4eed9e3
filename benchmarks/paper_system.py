"""The paper's system, the learned APR with the learned RPR, on fresh demo-room trajectories, beside the
geometric RPRs and the true motion.

Each trajectory is rendered at the models' size with its exact depth
(`vkfpos_filter.workflows.demo.demo_sequence`). For each one: the learned RPR's RMS error as a share of
the motion (1 is predicting no motion) and its mean NEES a frame (6 axes); the default filter's EKF and
smoother against the APR alone (ratios of the median errors, translation / rotation) with the learned
RPR, the geometric RGB-D RPR, the monocular geometric RPR (its rotation; the translation left to the
motion prior) and the true motion with white noise of 0.5 mm and 0.02 deg an axis (the ceiling). Seeds
9601-9610 are fresh: no choice of the models (their size, motion layer, training, calibration; chosen on
the validation split and seeds 9301-9305) ever saw them.

    python benchmarks/paper_system.py [--models DIR] [--seeds 9601 ... 9610] [--frames 300]
"""

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from odometry import medians, motion_errors, true_motion

from vkfpos_filter.fusion.sequences import filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.localization.trained_on import trained_textures
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.vision.odometry import geometric_rpr
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence

#: The ceiling's white noise an axis: 0.5 mm and 0.02 deg.
CEILING_SIGMA = (0.5e-3, np.radians(0.02))


def model_size(models):
    """(width, height) the encoder resizes to: the size the demo room renders at."""
    kind, value = models.image_spec.resize
    if kind != "exact":
        raise SystemExit(f"the models resize to {kind}={value}: this benchmark needs an exact size")
    return value[1], value[0]


def training_seconds(folder):
    """The training's wall time (s) that ``training.json`` records, or None."""
    path = Path(folder) / "training.json"
    return json.loads(path.read_text()).get("seconds") if path.is_file() else None


def rows_for(sequence, models, rng):
    """The learned RPR's figures and the EKF's and smoother's ratios to the APR alone for every RPR."""
    learned = predict(sequence, models, progress=False)
    gt = sequence.poses
    apr = medians(single_shot(learned), gt)
    steps = np.ones(len(sequence) - 1, bool)
    _, _, nees, ratio = motion_errors(sequence, learned.rpr_pose, learned.rpr_log_var, steps)
    monocular = dataclasses.replace(sequence, _depth_reader=None)
    sources = {
        "learned": learned,
        "RGB-D": dataclasses.replace(learned, **_rpr(geometric_rpr(sequence, progress=False))),
        "monocular": dataclasses.replace(learned, **_rpr(geometric_rpr(monocular, progress=False))),
        "true motion": dataclasses.replace(learned, **_rpr(true_motion(sequence, CEILING_SIGMA, rng))),
    }
    ekf = {name: np.divide(medians(filter_sequence(p), gt), apr) for name, p in sources.items()}
    ekf["learned, fixed noise"] = np.divide(medians(filter_sequence(learned, noise="fixed"), gt), apr)
    smoother = {name: np.divide(medians(smooth_sequence(p), gt), apr) for name, p in sources.items()}
    return {"apr": apr, "ratio": ratio, "nees": nees, "ekf": ekf, "smoother": smoother}


def _rpr(source):
    pose, log_var, valid = source
    return {"rpr_pose": pose, "rpr_log_var": log_var, "rpr_valid": valid}


def summary(rows):
    """The medians over the trajectories and the counts the targets name."""
    ratio = np.array([r["ratio"] for r in rows])
    nees = np.array([r["nees"] for r in rows])
    ekf = np.array([r["ekf"]["learned"] for r in rows])
    smoother = np.array([r["smoother"]["learned"] for r in rows])
    monocular = np.array([r["ekf"]["monocular"] for r in rows])
    n = len(rows)
    lines = [
        f"learned RPR: RMS error {np.median(ratio[:, 0]):.2f} / {np.median(ratio[:, 1]):.2f} of the motion, "
        f"mean NEES a frame {np.median(nees):.1f} (medians over the {n})",
        f"EKF/APR {np.median(ekf[:, 0]):.2f} / {np.median(ekf[:, 1]):.2f}, smoother/APR "
        f"{np.median(smoother[:, 0]):.2f} / {np.median(smoother[:, 1]):.2f}",
        f"EKF ahead of the APR in both medians on {int(np.sum(np.all(ekf < 1, axis=1)))} of {n}; more than 2 % "
        f"behind in either on {int(np.sum(np.any(ekf > 1.02, axis=1)))} (worst {ekf.max():.3f})",
        f"EKF rotation with the learned RPR at least as good as with the monocular geometric RPR on "
        f"{int(np.sum(ekf[:, 1] <= monocular[:, 1]))} of {n}",
    ]
    fixed = np.array([r["ekf"]["learned, fixed noise"] for r in rows])
    lines.append(
        f"with the noise fixed (the networks' variances as given): EKF/APR {np.median(fixed[:, 0]):.2f} / "
        f"{np.median(fixed[:, 1]):.2f}, ahead in both on {int(np.sum(np.all(fixed < 1, axis=1)))} of {n}"
    )
    for name in ("RGB-D", "monocular", "true motion"):
        e = np.array([r["ekf"][name] for r in rows])
        s = np.array([r["smoother"][name] for r in rows])
        lines.append(f"{name}: EKF/APR {np.median(e[:, 0]):.2f} / {np.median(e[:, 1]):.2f}, smoother/APR "
                     f"{np.median(s[:, 0]):.2f} / {np.median(s[:, 1]):.2f}, EKF ahead in both on "
                     f"{int(np.sum(np.all(e < 1, axis=1)))} of {n}")  # fmt: skip
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=str(DEMO_MODELS), help="model folder (default: the shipped demo models)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(9601, 9611)))
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    models = load_models(args.models, spinning=True)
    size = model_size(models)
    textures = trained_textures(args.models) or "nearest"  # the renders as the models know them
    seconds = training_seconds(args.models)
    print(f"models {args.models} at {size[0]}x{size[1]} ({textures} textures); training "
          + (f"{seconds / 60:.1f} min" if seconds else "time not recorded"))  # fmt: skip
    print(
        "\n| seed | APR alone (m / deg) | learned RPR RMS (of the motion t, r) | its NEES | EKF/APR learned | "
        "(fixed noise) | smoother/APR learned | EKF/APR RGB-D | EKF/APR monocular | EKF/APR true motion |"
    )
    print("|---|---|---|---:|---|---|---|---|---|---|")
    rng = np.random.default_rng(2026)  # the ceiling's noise
    rows = []
    for seed in args.seeds:
        row = rows_for(demo_sequence(args.frames, seed, size, textures=textures), models, rng)
        rows.append(row)
        cells = [f"{row['apr'][0]:.3f} / {row['apr'][1]:.2f}", f"{row['ratio'][0]:.2f}, {row['ratio'][1]:.2f}",
                 f"{row['nees']:.1f}", *(f"{x[0]:.2f} / {x[1]:.2f}" for x in (row["ekf"]["learned"],
                 row["ekf"]["learned, fixed noise"], row["smoother"]["learned"], row["ekf"]["RGB-D"],
                 row["ekf"]["monocular"], row["ekf"]["true motion"]))]  # fmt: skip
        print(f"| {seed} | " + " | ".join(cells) + " |", flush=True)
    print()
    print("\n".join(summary(rows)))


if __name__ == "__main__":
    main()
