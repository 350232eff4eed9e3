"""The demo: the shipped networks localize a synthetic sequence they never saw.

It renders a held-out trajectory in the scene the demo models were trained in,
runs the ONNX models through the pipeline (the encoder once per frame), and
compares single-shot APR, RPR dead-reckoning, the EKF and the smoother against
the ground truth. The models are installed with the package (:data:`DEMO_MODELS`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from ._files import check_outputs, write_json
from .datasets import Sequence
from .datasets.synthetic import DATASET_FROM_SCENE, Scene, render_sequence, scene_trajectory
from .errors import InputError
from .evaluation import apr_consistency_lines, consistency_lines, paper_table
from .methods import METHODS, comparison, label, run_methods
from .metrics import nis_summary
from .onnx_models import load_models
from .pipeline import predict
from .plots import Matched, report_figure
from .predictions import save_predictions
from .trajectory import Trajectory
from .trajectory_io import write_trajectory

if TYPE_CHECKING:
    from ._typing import PathLike
    from .options import FilterOptions

__all__ = ["DEMO_MODELS", "run_demo", "demo_sequence"]

#: The shipped demo models: installed with the package, so `vkfpos demo` runs from any install.
DEMO_MODELS = Path(__file__).resolve().parent / "demo_models"


def demo_sequence(frames: int = 300, seed: int = 2026, size: tuple[int, int] = (128, 96)) -> Sequence:
    """A held-out sequence of the demo scene, rendered in memory; poses in the dataset frame."""
    scene = Scene.demo()
    timestamps, poses = scene_trajectory(scene, frames, int(np.random.default_rng([seed, 0]).integers(2**31)))
    images = list(render_sequence(scene, poses, *size))
    return Sequence(f"demo-seed{seed}", timestamps, DATASET_FROM_SCENE @ poses, None, _reader=lambda i: images[i])


def run_demo(
    out_dir: PathLike = "vkfpos-demo", *, models: PathLike | None = None, frames: int = 300, seed: int = 2026,
    options: FilterOptions | None = None, progress: bool = True,
) -> dict:  # fmt: skip
    """Run the demo and write its files; returns the report (also written as report.json).

    Files in ``out_dir``: ``<method>.tum`` for the four methods, ``predictions.npz``,
    ``ekf.npz`` (with covariances), ``demo.png`` and ``report.json`` whose
    ``methods`` hold, per method, the keys of ``vkfpos eval --json`` (with the NIS summary of the
    filtered ones), and ``consistency`` the lines ``vkfpos demo`` prints about the uncertainty.
    ``options`` (a FilterOptions) default to the library's.
    """
    folder = Path(models) if models is not None else DEMO_MODELS
    if not folder.is_dir():
        raise InputError(f"{folder}: the demo models are not there; pass --models DIR")
    if frames < 2:
        raise InputError(f"the demo needs at least 2 frames, got {frames}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} (--out) is not a folder; the demo writes its files into one")
    names = ["predictions.npz", *(f"{m}.tum" for m in METHODS), "ekf.npz", "ground_truth.tum", "demo.png"]
    if out.is_dir():  # a new folder holds nothing to overwrite
        check_outputs([("--models", folder)], [("--out", out / name) for name in names + ["report.json"]])
    out.mkdir(parents=True, exist_ok=True)
    model_set = load_models(folder, spinning=True)
    size = model_set.image_spec.resize[1][::-1] if model_set.image_spec.resize[0] == "exact" else (128, 96)
    sequence = demo_sequence(frames, seed, size)
    predictions = predict(sequence, model_set, progress=progress)
    save_predictions(out / "predictions.npz", predictions)
    trajectories = run_methods(predictions, options)
    gt = Trajectory(sequence.timestamps, cast(np.ndarray, sequence.poses))  # rendered: known
    labelled = comparison(trajectories, gt, options)
    results = dict(zip(trajectories, labelled.values(), strict=True))
    for name in ("ekf", "smoother"):
        results[name]["nis"] = nis_summary(trajectories[name].nis, trajectories[name].accepted)
    consistency = apr_consistency_lines(trajectories["single_shot"], gt)
    consistency += consistency_lines("EKF", trajectories["ekf"], gt)
    consistency += consistency_lines("smoother", trajectories["smoother"], gt, smoother=True)
    for name, trajectory in trajectories.items():
        write_trajectory(out / f"{name}.tum", trajectory)
    trajectories["ekf"].save_npz(out / "ekf.npz")
    write_trajectory(out / "ground_truth.tum", gt)
    matched = [
        Matched(label(name, options), t.timestamps, t.poses, gt.poses, t.covs if name in ("ekf", "smoother") else None)
        for name, t in trajectories.items()
    ]
    report_figure(out / "demo.png", gt.poses, matched, title=f"demo: {sequence.name}")
    report = {
        "sequence": sequence.name,
        "frames": frames,
        "models": str(folder),
        "methods": results,
        "consistency": consistency,
        "table": paper_table(labelled),
    }
    written = ["predictions.npz"] + [f"{name}.tum" for name in trajectories] + ["ekf.npz", "ground_truth.tum"]
    report["files"] = written + ["demo.png", "report.json"]
    write_json(out / "report.json", report)
    return report
