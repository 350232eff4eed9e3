"""`vkfpos filter`: fuse a predictions file into a trajectory."""

import sys

from .._files import check_outputs
from ._common import (
    ConsistencyReport,
    add_filter_options,
    add_rerun_option,
    announce_compilation,
    check_rerun,
    filter_options,
    require_npz,
)


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "filter",
        help="filter (or smooth) a predictions .npz into a TUM trajectory",
        description="Fuse APR measurements and RPR controls of a predictions file with the SE(3) EKF "
        "(and, with --smooth, the RTS smoother). Prints a summary and, when the file holds gt_pose, "
        "the errors of APR alone, RPR dead-reckoning, the EKF and the smoother.",
    )
    parser.add_argument("predictions", metavar="PRED.npz", help="predictions file (see the README)")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.tum",
                        help="trajectory to write, in the format of its extension: .tum or .txt (TUM), .kitti, "
                        ".euroc, .csv, or .npz (poses and covariances)")  # fmt: skip
    parser.add_argument("--smooth", action="store_true", help="write the smoothed trajectory instead of the filtered")
    parser.add_argument("--save-npz", metavar="OUT.npz", help="also write poses, covariances, NIS and acceptance")
    parser.add_argument("--quiet", action="store_true",
                        help="print only what was written and, with ground truth, the error table")  # fmt: skip
    add_rerun_option(parser)
    add_filter_options(parser)
    parser.set_defaults(run=run)


def run(args):
    from .._files import written_together
    from ..data.predictions import load_predictions
    from ..data.trajectory import Trajectory
    from ..data.trajectory_io import output_format, write_trajectory
    from ..evaluation.methods import comparison, run_methods
    from ..evaluation.reports import apr_consistency_lines, consistency_lines, paper_table
    from ..fusion.sequences import filter_sequence, single_shot, smooth_sequence

    written = [("-o", args.output), ("--save-npz", args.save_npz)]
    check_outputs([("PRED.npz", args.predictions)], written)
    output_format(args.output)  # a name whose extension names a format, before any work
    if args.save_npz:
        require_npz(args.save_npz, "--save-npz", "the poses and covariances file")
    check_rerun(args.rerun, [("PRED.npz", args.predictions)], written)
    predictions = load_predictions(args.predictions)
    announce_compilation()
    options = filter_options(args)
    filtered = filter_sequence(predictions, options)
    smoothed = smooth_sequence(predictions, options) if args.smooth or predictions.gt_pose is not None else None
    result = smoothed if args.smooth else filtered
    with written_together():  # both or neither
        write_trajectory(args.output, result)  # in the format of its extension
        if args.save_npz:
            result.save_npz(args.save_npz)
    valid = predictions.apr_valid
    updates = int(valid.sum()) - 1
    rejected = int((valid & ~filtered.accepted).sum())
    gt = Trajectory(predictions.timestamps, predictions.gt_T) if predictions.gt_pose is not None else None
    if not args.quiet:
        print(f"{args.predictions}: {len(predictions)} frames, {updates + 1} with an APR")
        print(f"APR updates rejected by the gate: {rejected} of {updates}")
        if not predictions.all_rpr_valid:
            missing = int((~predictions.rpr_valid).sum())
            print(f"{missing} of {len(predictions) - 1} steps without a relative pose (rpr_valid False): bridged by "
                  "the constant-velocity prior of the steps before")  # fmt: skip
    consistency = ConsistencyReport("filter", args.verbose)
    if gt is not None:
        consistency.add(apr_consistency_lines(single_shot(predictions, options), gt))
    for name, trajectory in (("EKF", filtered), ("smoother", smoothed)):
        if trajectory is not None and (name == "EKF" or gt is not None):
            consistency.add(consistency_lines(name, trajectory, gt, smoother=name == "smoother"))
    consistency.close()
    print(f"wrote {args.output}" + (f" and {args.save_npz}" if args.save_npz else ""))
    if gt is not None:
        trajectories = run_methods(
            predictions, options, ("single_shot", "rpr_only") if predictions.has_rpr else ("single_shot",)
        )
        trajectories.update(ekf=filtered, smoother=smoothed)
        print()
        print(paper_table(comparison(trajectories, gt, options)))
    if args.rerun:
        _record(args, predictions, options, filtered, smoothed, gt)
    sys.stdout.flush()
    return 0


def _record(args, predictions, options, filtered, smoothed, gt):
    from ..evaluation.methods import run_methods
    from ..evaluation.recording import Recorder, record_sequence

    methods = ("single_shot", "rpr_only") if predictions.has_rpr else ("single_shot",)
    trajectories = {**run_methods(predictions, options, methods), "ekf": filtered}
    if smoothed is not None:
        trajectories["smoother"] = smoothed
    with Recorder(args.rerun) as recorder:
        record_sequence(recorder, trajectories, truth=gt, threshold=options.threshold)
    print(f"recorded {args.rerun} (open it with `vkfpos view {args.rerun}`)")
