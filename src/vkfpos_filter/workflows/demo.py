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

from .._files import check_outputs, write_json
from ..data.predictions import save_predictions
from ..data.trajectory import Trajectory
from ..data.trajectory_io import write_trajectory
from ..datasets import Sequence
from ..datasets.synthetic import DATASET_FROM_SCENE, Scene, render_sequence, scene_trajectory, to_uint8
from ..errors import InputError
from ..evaluation.labels import METHODS, label
from ..evaluation.methods import comparison, run_methods
from ..evaluation.metrics import nis_summary
from ..evaluation.plots import Matched, report_figure
from ..evaluation.recording import Recorder, is_url, record_sequence
from ..evaluation.reports import apr_consistency_lines, consistency_lines, paper_table
from ..fusion.options import FilterOptions
from ..localization.pipeline import predict
from ..localization.trained_on import trained_size, trained_textures
from ..networks.onnx_models import SHIPPED_MODELS, load_models
from ..vision.odometry import with_geometric_rpr

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = ["DEMO_MODELS", "run_demo", "demo_sequence", "demo_view", "rendered_sequence"]

#: The shipped demo models: installed with the package, so `vkfpos demo` runs from any install.
DEMO_MODELS = SHIPPED_MODELS["demo"]


def demo_view(models: PathLike = DEMO_MODELS) -> tuple[tuple[int, int], str]:
    """(width, height) and texture filter of the renders the models in ``models`` were trained on (their
    ``training.json``; the shipped ones by default), for :func:`demo_sequence`: 128x96 point-sampled where
    nothing is recorded."""
    return trained_size(models) or (128, 96), trained_textures(models) or "nearest"


def demo_sequence(
    frames: int = 300, seed: int = 2026, size: tuple[int, int] = (128, 96), depth_noise: float = 0.0,
    depth_offset: float = 0.0, textures: str = "nearest",
) -> Sequence:  # fmt: skip
    """A held-out sequence of the demo scene, rendered in memory with its depth (exact, or Kinect-like with
    ``depth_noise`` c: :meth:`~vkfpos_filter.datasets.synthetic.Scene.sensor_depth`) and intrinsics; poses in
    the dataset frame. ``depth_offset`` (m) puts the depth camera that far along the colour camera's x axis,
    its depth left unregistered to the colour images (as 7-Scenes' Kinect depth is). ``textures``: the
    scene's texture filter (:class:`~vkfpos_filter.datasets.synthetic.Scene`)."""
    timestamps, poses = scene_trajectory(Scene.demo(), frames, int(np.random.default_rng([seed, 0]).integers(2**31)))
    return rendered_sequence(f"demo-seed{seed}", timestamps, poses, size=size, depth_noise=depth_noise,
                             depth_offset=depth_offset, seed=seed, textures=textures)  # fmt: skip


def rendered_sequence(
    name: str, timestamps: np.ndarray, poses: np.ndarray, *, size: tuple[int, int] = (128, 96),
    depth_noise: float = 0.0, depth_offset: float = 0.0, seed: int = 0, textures: str = "nearest",
) -> Sequence:  # fmt: skip
    """The demo scene rendered in memory along scene-frame poses (N, 4, 4) at ``timestamps`` (N,), with depth
    and intrinsics as :func:`demo_sequence`'s (``seed`` draws the depth's noise); poses in the dataset
    frame. A real path goes in with :func:`vkfpos_filter.datasets.synthetic.path_in_scene`."""
    scene = Scene.demo(textures)
    if depth_noise == 0 and depth_offset == 0:  # the exact, registered depth: one cast of the rays a frame
        views = [scene.render_with_depth(T, *size) for T in poses]
        images, depths = [to_uint8(image) for image, _ in views], [depth for _, depth in views]
    else:
        images = list(render_sequence(scene, poses, *size))
        rng = np.random.default_rng([seed, 1])
        offset = np.eye(4)
        offset[0, 3] = depth_offset
        depth_poses = poses @ offset  # T_wd = T_wc T_cd
        depths = [scene.sensor_depth(T, *size, rng, depth_noise) if depth_noise else scene.depth(T, *size)
                  for T in depth_poses]  # fmt: skip
    return Sequence(name, np.asarray(timestamps, float), DATASET_FROM_SCENE @ poses, None,
                    _reader=lambda i: images[i], intrinsics=Scene.opencv_intrinsics(*size),
                    _depth_reader=lambda i: depths[i])  # fmt: skip


#: The methods the demo runs on the learned APR with the geometric RPR.
GEOMETRIC_METHODS = ("rpr_only", "ekf", "smoother")


def run_demo(
    out_dir: PathLike = "vkfpos-demo", *, models: PathLike | None = None, frames: int = 300, seed: int = 2026,
    options: FilterOptions | None = None, progress: bool = True, rerun: PathLike | str | None = None,
) -> dict:  # fmt: skip
    """Run the demo and write its files; returns the report (also written as report.json).

    Two systems run on the same images: the paper's (the learned APR and RPR) and the learned APR with
    the geometric RPR of :mod:`vkfpos_filter.vision.odometry` (the rendered depth and intrinsics).

    Files in ``out_dir``: ``<method>.tum`` for the four methods of the paper's system and
    ``<method>_geometric.tum`` for the other's, ``predictions.npz`` and ``predictions_geometric.npz``,
    ``ekf.npz`` (with covariances), ``demo.png`` and ``report.json`` whose ``methods`` hold, per method,
    the keys of ``vkfpos eval --json`` (with the NIS summary of the filtered ones), and ``consistency``
    the lines ``vkfpos demo -v`` prints about the uncertainty. ``options`` (a FilterOptions) default to
    the library's. ``rerun``: also record the run (:mod:`vkfpos_filter.evaluation.recording`) into this ``.rrd`` file,
    or stream it to this viewer URL.
    """
    folder, out = _checked_demo_arguments(out_dir, models, frames, rerun)
    out.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(rerun, application_id="vkfpos_demo") if rerun is not None else None
    model_set = load_models(folder, spinning=True)
    size = model_set.image_spec.resize[1][::-1] if model_set.image_spec.resize[0] == "exact" else (128, 96)
    sequence = demo_sequence(frames, seed, size, textures=trained_textures(folder) or "nearest")
    predictions = predict(sequence, model_set, progress=progress)
    save_predictions(out / "predictions.npz", predictions)
    trajectories = run_methods(predictions, options)
    gt = Trajectory(sequence.timestamps, cast(np.ndarray, sequence.poses))  # rendered: known
    width, t0 = sequence.read_image(0).shape[1], sequence.timestamps[0]

    def on_pair(k, motion):  # the geometric RPR's tracks into frame k, recorded
        recorder.tracks(k, sequence.timestamps[k] - t0, motion.tracks, width)

    recorded = on_pair if recorder is not None else None
    geometric = with_geometric_rpr(predictions, sequence, progress=progress, on_pair=recorded,
                                   max_speed=(options or FilterOptions()).max_speed)  # fmt: skip
    save_predictions(out / "predictions_geometric.npz", geometric)
    trajectories.update({f"{m}_geometric": t for m, t in run_methods(geometric, options, GEOMETRIC_METHODS).items()})
    labelled, results, consistency = _demo_results(trajectories, gt, options)
    _write_demo_files(out, trajectories, gt, sequence.name, options)
    if recorder is not None:
        with recorder:
            threshold = (options or FilterOptions()).threshold
            record_sequence(recorder, trajectories, truth=gt, sequence=sequence, threshold=threshold)
    report = {
        "sequence": sequence.name,
        "frames": frames,
        "models": str(folder),
        "methods": results,
        "consistency": consistency,
        "table": paper_table(labelled),
        "bridged": int((~np.asarray(geometric.rpr_valid)).sum()),
    }
    written = ["predictions.npz", "predictions_geometric.npz"] + [f"{name}.tum" for name in trajectories]
    written += ["ekf.npz", "ground_truth.tum"]
    report["files"] = written + ["demo.png", "report.json"]
    write_json(out / "report.json", report)
    return report


def _checked_demo_arguments(out_dir, models, frames, rerun):
    """(the models' folder, the output folder) of :func:`run_demo`, checked: nothing of the user's is
    overwritten, and the recording goes to neither."""
    folder = Path(models) if models is not None else DEMO_MODELS
    if not folder.is_dir():
        raise InputError(f"{folder}: the demo models are not there; pass --models DIR")
    if frames < 2:
        raise InputError(f"the demo needs at least 2 frames, got {frames}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} (--out) is not a folder; the demo writes its files into one")
    names = ["predictions.npz", "predictions_geometric.npz", *(f"{m}.tum" for m in METHODS), "ekf.npz",
             "ground_truth.tum", "demo.png", *(f"{m}_geometric.tum" for m in GEOMETRIC_METHODS)]  # fmt: skip
    if out.is_dir():  # a new folder holds nothing to overwrite
        check_outputs([("--models", folder)], [("--out", out / name) for name in names + ["report.json"]])
    into_out = rerun is not None and not is_url(str(rerun)) and Path(rerun).parent.resolve() == out.resolve()
    if rerun is not None and not is_url(str(rerun)) and (out.is_dir() or not into_out):  # (a new --out: made)
        check_outputs([("--models", folder)] + [("--out", out / name) for name in names], [("--rerun", rerun)])
    return folder, out


def _demo_results(trajectories, gt, options):
    """(results by label, results by method key with the filters' NIS, the consistency lines)."""
    labelled = {label(name, options): result for name, result in zip(
        trajectories, comparison(trajectories, gt, options).values(), strict=True)}  # fmt: skip
    results = dict(zip(trajectories, labelled.values(), strict=True))
    for name in ("ekf", "smoother", "ekf_geometric", "smoother_geometric"):
        results[name]["nis"] = nis_summary(trajectories[name].nis, trajectories[name].accepted)
    consistency = apr_consistency_lines(trajectories["single_shot"], gt)
    consistency += consistency_lines("EKF", trajectories["ekf"], gt)
    consistency += consistency_lines("smoother", trajectories["smoother"], gt, smoother=True)
    consistency += consistency_lines("EKF, geometric RPR", trajectories["ekf_geometric"], gt)
    return labelled, results, consistency


def _write_demo_files(out, trajectories, gt, name, options):
    """Each method's ``.tum``, the EKF's ``.npz``, the ground truth and ``demo.png`` into ``out``."""
    for method, trajectory in trajectories.items():
        write_trajectory(out / f"{method}.tum", trajectory)
    trajectories["ekf"].save_npz(out / "ekf.npz")
    write_trajectory(out / "ground_truth.tum", gt)
    matched = [
        Matched(
            label(method, options),
            t.timestamps,
            t.poses,
            gt.poses,
            t.covs if method.startswith(("ekf", "smoother")) else None,
        )
        for method, t in trajectories.items()
    ]
    report_figure(out / "demo.png", gt.poses, matched, title=f"demo: {name}")
