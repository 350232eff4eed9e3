"""`vkfpos run`: images to trajectories with ONNX models."""

import dataclasses
import re
import sys
from pathlib import Path

from .._files import check_outputs, derived_path
from ..errors import InputError, VkfposError
from ._common import (
    MODELS_HELP,
    MODELS_METAVAR,
    ConsistencyReport,
    add_camera_options,
    add_filter_options,
    add_rerun_option,
    announce_compilation,
    check_rerun,
    filter_options,
    missing_steps_line,
    models_argument,
    monocular_line,
    require_npz,
    with_camera,
)


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "run",
        help="localize images with ONNX models (APR + RPR) and filter",
        description="Run the networks over every sequence of INPUT (anything `open_dataset` reads: 7-Scenes, "
        "Cambridge, TUM RGB-D, a folder of images or a video), filter or smooth, and write one TUM trajectory "
        "per sequence. With ground truth it also writes it beside each trajectory (OUT_gt.tum) and prints single-shot, "
        "EKF and smoother errors.",
    )
    parser.add_argument("input", metavar="INPUT", nargs="?", help="dataset folder, image folder or video")
    parser.add_argument(
        "--camera",
        metavar="SOURCE",
        help="localize live, frame by frame, instead of INPUT: a device index (0), a device path, a video file "
        "or a stream URL (OpenCV); each pose is written and flushed as it is estimated",
    )
    parser.add_argument("--max-frames", type=int, metavar="N", help="with --camera: stop after N frames")
    parser.add_argument(
        "--lag",
        type=int,
        default=0,
        metavar="L",
        help="with --camera: write each frame smoothed over L more (default 0)",
    )
    parser.add_argument("--models", required=True, type=models_argument, metavar=MODELS_METAVAR, help=MODELS_HELP)
    parser.add_argument("-o", "--output", required=True, metavar="OUT.tum",
                        help="trajectory to write, in the format of its extension: .tum or .txt (TUM), .kitti, "
                        ".euroc, .csv, or .npz (poses and covariances)")  # fmt: skip
    parser.add_argument(
        "--mode", choices=("single", "filter", "smooth"), default="filter", help="what -o gets (default filter)"
    )
    parser.add_argument("--predictions", metavar="PRED.npz", help="also write the predictions file")
    add_camera_options(parser)
    parser.add_argument(
        "--rpr",
        choices=RPR_SOURCES,
        help="the relative poses: the models' RPR network (the default where they have one), the frames' "
        "geometry (needs intrinsics; RGB-D with depth images, 7-Scenes-style frame-XXXXXX.depth.png as `vkfpos "
        "synth` writes or --depth, else monocular: the rotation alone), or none (the constant-velocity prior, "
        "the default for an APR alone)",
    )
    parser.add_argument("--batch", type=int, default=16, metavar="N", help="frames per inference call (default 16)")
    parser.add_argument(
        "--provider",
        metavar="P",
        help="onnxruntime execution provider, e.g. CUDAExecutionProvider (default: CUDA where the installed "
        "onnxruntime has it, else CPU; the default install is the CPU build, see the README's GPU paragraph)",
    )
    parser.add_argument("--skip-unreadable", action="store_true", help="skip images that do not decode (counted)")
    parser.add_argument("--split", choices=("train", "test"), help="only this split of the dataset")
    add_rerun_option(parser, stream=True)
    parser.add_argument("--poses", metavar="FILE", help="poses file of an image folder or video (ground truth)")
    _add_bag_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_filter_options(parser)
    parser.set_defaults(run=run)


#: Where `run` takes the relative poses from (--rpr).
RPR_SOURCES = ("network", "geometric", "none")


def _rpr_source(args, models, sequences):
    """The --rpr choice, checked against the models and the sequences before any work."""
    from ..localization.online_arguments import chosen_rpr

    source = chosen_rpr(models, args.rpr, flag="--rpr", source=str(args.models))
    if source == "geometric":
        lacking = next((s for s in sequences if s.intrinsics is None), None)
        if lacking is not None:
            raise InputError(f"{args.input}: the sequence {lacking.name} has no intrinsics; --rpr geometric needs "
                             "them (--intrinsics fx,fy,cx,cy or an OpenCV calibration file)")  # fmt: skip
        for sequence in sequences:
            if not sequence.has_depth:
                print(monocular_line(sequence.name), file=sys.stderr)
    return source


def _with_rpr(p, sequence, source, progress, recorder=None, max_speed=None, skip_unreadable=False):
    """The predictions with their relative poses from ``source`` (see --rpr); the geometric RPR's tracks
    recorded into ``recorder``, and the steps it cannot answer said in one line, with why."""
    if source == "none":
        return dataclasses.replace(p, rpr_pose=None, rpr_log_var=None, rpr_valid=None, rpr_cov=None)
    if source == "geometric":
        from ..vision.odometry import with_geometric_rpr

        width, t0 = sequence.read_image(0).shape[1], sequence.timestamps[0]
        reasons = {}

        def on_pair(k, motion):
            if recorder is not None:
                recorder.tracks(k, sequence.timestamps[k] - t0, motion.tracks, width)
            if not motion.valid:
                reasons[k - 1] = motion.reason

        joined = with_geometric_rpr(p, sequence, progress=progress, on_pair=on_pair, max_speed=max_speed,
                                    skip_unreadable=skip_unreadable)  # fmt: skip
        if reasons:
            print(missing_steps_line(sequence.name, reasons), file=sys.stderr)
        return joined
    return p


def output_paths(path, names):
    """One output path per sequence: the path itself, or PATH_STEM_<name><suffix> when there are several
    (the dataset folder that every name starts with is left out: out_seq-01.tum, not out_chess_seq-01.tum)."""
    path = Path(path)
    if len(names) == 1:
        return [path]
    parts = [name.split("/") for name in names]
    if all(len(p) > 1 for p in parts) and len({p[0] for p in parts}) == 1:
        names = ["/".join(p[1:]) for p in parts]
    clean = [re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") for name in names]
    return [derived_path(path, name) for name in clean]


def _recording_targets(target, names):
    """Where each sequence's recording goes: --rerun's file (one per sequence, named as -o's are), or its URL."""
    from ..evaluation.recording import is_url

    if target is None:
        return []
    return [target] * len(names) if is_url(target) else output_paths(target, names)


def ground_truth_path(path):
    """Where `run` writes the ground truth of the trajectory it writes to ``path``: PATH_STEM_gt<suffix>."""
    return derived_path(path, "gt")


def run(args):
    if (args.input is None) == (args.camera is None):
        raise InputError("give INPUT (a dataset, image folder or video) or --camera SOURCE, one of them")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.camera is not None:
        from ..data.trajectory_io import output_format
        from .camera import run_camera

        check_outputs([("--camera", args.camera)], [("-o", args.output)])
        if output_format(args.output) != "tum":
            raise InputError(f"{args.output} (-o): --camera writes a TUM line a frame as they come; give a .tum or "
                             ".txt name")  # fmt: skip
        check_rerun(args.rerun, [("--camera", args.camera), ("--models", args.models)], [("-o", args.output)])
        return run_camera(args, filter_options(args))
    return _run_offline(args)


def _add_bag_options(parser):
    """--image-topic and --camera-info-topic: what a ROS bag as INPUT is read for."""
    parser.add_argument(
        "--image-topic", metavar="TOPIC",
        help="with a ROS bag as INPUT (.bag, .mcap or a ROS 2 bag folder; the [ros] extra): the topic of its "
        "images (sensor_msgs/Image or CompressedImage); without it the bag's image topics are named",
    )  # fmt: skip
    parser.add_argument(
        "--camera-info-topic", metavar="TOPIC",
        help="with a ROS bag: its sensor_msgs/CameraInfo topic, the intrinsics and distortion of --rpr geometric",
    )  # fmt: skip


def _sequences(args, open_dataset):
    """The sequences of INPUT: a ROS bag's image topic, or anything open_dataset reads."""
    from ..datasets.rosbag import is_bag, open_bag

    if is_bag(args.input):
        return [open_bag(args.input, args.image_topic, args.camera_info_topic)]
    if args.image_topic or args.camera_info_topic:
        raise InputError(f"{args.input}: --image-topic and --camera-info-topic are for a ROS bag (.bag, .mcap or a "
                         "ROS 2 bag folder)")  # fmt: skip
    return open_dataset(args.input, args.split, poses=args.poses)


def _run_offline(args):
    from ..datasets import open_dataset
    from ..evaluation.recording import Recorder
    from ..localization.pipeline import predict
    from ..localization.trained_on import training_mismatches
    from ..networks.onnx_models import load_models

    models = load_models(args.models, provider=args.provider, spinning=True)  # recorded frames: throughput
    sequences = _sequences(args, open_dataset)
    outputs, prediction_paths, gt_paths, recordings = _checked_outputs(args, sequences)
    mismatch = training_mismatches(models, sequences, args.input)
    if mismatch is not None:
        print(f"vkfpos run: warning: {mismatch}", file=sys.stderr)
    sequences = with_camera(args, sequences)
    source = _rpr_source(args, models, sequences)
    options = filter_options(args)
    announce_compilation()
    tables, consistency = [], ConsistencyReport("run", args.verbose)
    for k, sequence in enumerate(sequences):
        try:
            p = predict(sequence, models, batch=args.batch, skip_unreadable=args.skip_unreadable,
                        progress=not args.quiet)  # fmt: skip
            recorder = Recorder(recordings[k], application_id="vkfpos_run") if args.rerun else None
            p = _with_rpr(p, sequence, source, not args.quiet, recorder, options.max_speed, args.skip_unreadable)
        except VkfposError as error:
            if k == 0:
                raise
            done = ", ".join(str(path) for path in outputs[:k])
            raise type(error)(f"{error} (the sequences before it are finished and kept: {done})") from error
        paths = (outputs[k], prediction_paths[k] if prediction_paths else None, gt_paths[k])
        recording = recordings[k] if args.rerun else None
        table = _filter_and_write(args, sequence, p, options, paths, (recorder, recording), consistency)
        if table is not None:
            tables.append((sequence.name, table))
    consistency.close()
    for name, text in tables:
        print(f"\n{name}:\n{text}")
    return 0


def _checked_outputs(args, sequences):
    """(-o's, --predictions' (or None), the ground truths' and the recordings' paths), a sequence each,
    checked against every input, and their names against their formats."""
    from ..data.trajectory_io import output_format

    outputs = output_paths(args.output, [s.name for s in sequences])
    prediction_paths = output_paths(args.predictions, [s.name for s in sequences]) if args.predictions else None
    gt_paths = [
        ground_truth_path(out) if s.poses is not None else None for out, s in zip(outputs, sequences, strict=True)
    ]
    written = [("-o", path) for path in outputs] + [("--predictions", path) for path in prediction_paths or ()]
    written += [("ground truth", path) for path in gt_paths if path is not None]
    recordings = _recording_targets(args.rerun, [s.name for s in sequences])
    intrinsics = args.intrinsics if args.intrinsics and Path(args.intrinsics).is_file() else None
    inputs = [("INPUT", args.input), ("--poses", args.poses), ("--models", args.models), ("--depth", args.depth)]
    check_outputs([*inputs, ("--intrinsics", intrinsics)], written)
    output_format(args.output)  # an extension that names a format (the rule above first: nothing over an input)
    if args.predictions:
        require_npz(args.predictions, "--predictions", "a predictions file")
    for target in recordings if args.rerun else ():
        check_rerun(target, [*inputs, ("--intrinsics", intrinsics)], written)
    return outputs, prediction_paths, gt_paths, recordings


def _filter_and_write(args, sequence, p, options, paths, recording, consistency):
    """Filter one sequence's predictions, write its files (``paths``: -o's, --predictions' or None, the
    ground truth's; ``recording``: (Recorder or None, its target)) and print what it did, its consistency
    lines into ``consistency`` (a ConsistencyReport); its error table (str), or None without ground truth."""
    from .._files import written_together
    from ..data.predictions import save_predictions
    from ..data.trajectory import Trajectory
    from ..data.trajectory_io import write_trajectory
    from ..evaluation.labels import label
    from ..evaluation.methods import comparison, run_methods
    from ..evaluation.recording import record_sequence
    from ..evaluation.reports import apr_consistency_lines, consistency_lines, paper_table

    output, prediction_path, gt_path = paths
    recorder, recording = recording
    bridged = 0 if p.rpr_valid is None else int((~p.rpr_valid).sum())
    skipped = int((~p.apr_valid).sum())
    chosen = {"single": "single_shot", "filter": "ekf", "smooth": "smoother"}[args.mode]
    smoothed = chosen == "smoother" or sequence.poses is not None  # written, or compared with the truth
    methods = ("single_shot", "ekf") + (("smoother",) if smoothed else ()) if len(p) > 1 else ("single_shot",)
    trajectories = run_methods(p, options, methods)
    result = trajectories.get(chosen, trajectories["single_shot"])
    gt = Trajectory(p.timestamps, sequence.poses) if sequence.poses is not None else None
    with written_together():  # a sequence's files all or none
        write_trajectory(output, result)  # in the format of its extension
        if prediction_path is not None:
            save_predictions(prediction_path, p)
        if gt is not None:
            write_trajectory(gt_path, gt)
    note = f", {skipped} unreadable image(s) skipped" if skipped else ""
    note += f", {bridged} step(s) without a geometric motion bridged by the motion prior" if bridged else ""
    if p.rpr_cov is not None:  # the geometric RPR's: say which
        note += ", geometric RPR: " + ("RGB-D" if sequence.has_depth else "monocular")
    also = "" if gt is None else f" and its ground truth {gt_path}"
    print(f"{sequence.name}: {len(p)} frames{note}; wrote {output} ({label(chosen, options)}){also}")
    if gt is not None and "ekf" in trajectories:
        name = f"{sequence.name} {label('single_shot', options)}"
        consistency.add(apr_consistency_lines(trajectories["single_shot"], gt, name))
    for key in ("ekf", "smoother"):
        if key in trajectories and (key == "ekf" or gt is not None):
            name = f"{sequence.name} {label(key, options)}"
            consistency.add(consistency_lines(name, trajectories[key], gt, smoother=key == "smoother"))
    if recorder is not None:
        with recorder:
            record_sequence(recorder, trajectories, truth=gt, sequence=sequence, threshold=options.threshold)
        print(f"{sequence.name}: recorded {recording} (open it with `vkfpos view {recording}`)")
    if gt is None:
        return None
    return paper_table(comparison(trajectories, gt, options), written=label(chosen, options))
