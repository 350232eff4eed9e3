"""`vkfpos compare`: several estimates (or saved results) against one ground truth, side by side."""

from pathlib import Path

from .._files import check_outputs
from ..errors import InputError
from ._common import add_json_option, emit_json, json_file, json_to_stdout
from ._io_options import GT_HELP, add_association_options, add_score_options, score_options


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "compare",
        help="tables (and a figure) of several estimates or saved results",
        description="Translation (m) and rotation (deg) errors of each estimate against the ground truth — "
        "median, mean, RMSE, max — with ATE, RPE and success rates, as Markdown tables. Each EST is a "
        "trajectory or results saved by `vkfpos eval -o RES.json` (which need no GT). "
        "`vkfpos compare GT EST [EST ...]` and `vkfpos compare EST [EST ...] --gt GT` both work.",
    )
    parser.add_argument("paths", metavar="EST", nargs="+", help="[GT] then estimates or saved results")
    parser.add_argument("--gt", metavar="GT", help=GT_HELP)
    parser.add_argument("--names", nargs="+", metavar="NAME", help="method names (default: file names)")
    parser.add_argument(
        "--align", choices=("none", "se3", "sim3"), default="none", help="alignment of trajectories (default none)"
    )
    add_json_option(parser, "the tables' numbers")
    parser.add_argument(
        "-o",
        "--output",
        "--plot",
        dest="plot",
        metavar="FIG",
        help="also draw the error distributions side by side (.png, .pdf, .svg; --plot: the older spelling, "
        "kept as an alias)",
    )
    add_score_options(parser)
    add_association_options(parser)
    parser.set_defaults(run=run)


def _split_paths(args):
    """(ground truth path or None, estimate paths) of the two command forms."""
    from ..evaluation.reports import saved_results

    if args.gt:
        return args.gt, args.paths
    if saved_results(args.paths[0]) is not None:  # saved results first: no ground truth given
        return None, args.paths
    if len(args.paths) < 2:
        raise InputError("give the ground truth and at least one estimate (GT EST ..., or EST ... --gt GT)")
    return args.paths[0], args.paths[1:]


def run(args):
    from ..data.trajectory_io import read_trajectory
    from ..evaluation.reports import comparison_table, evaluate, read_reference, rescored, saved_results

    gt_path, paths = _split_paths(args)
    names = args.names or [Path(p).stem for p in paths]
    if len(names) != len(paths):
        raise InputError(f"--names gives {len(names)} names for {len(paths)} estimates")
    inputs = [("GT", gt_path)] + [("EST", p) for p in paths] + [("--gt-times", args.gt_times)]
    check_outputs(inputs + [("--est-times", args.est_times)], [("--json", json_file(args.json)), ("-o", args.plot)])
    if args.plot:
        from ..evaluation.plots import check_figure_path

        check_figure_path(args.plot)
    gt = None if gt_path is None else read_reference(gt_path, args.gt_format, times=args.gt_times)
    results = {}
    for name, path in zip(names, paths, strict=True):
        saved = saved_results(path)
        if saved is not None:
            results[name] = (
                rescored(saved, **score_options(args)) if args.thresholds or args.median != "numpy" else saved
            )
            continue
        if gt is None:
            raise InputError(f"{path} is a trajectory: comparing it needs the ground truth (--gt GT)")
        estimate = read_trajectory(path, args.format, times=args.est_times)
        results[name] = evaluate(
            estimate, gt, align=args.align, max_diff=args.t_max_diff, offset=args.t_offset, per_frame=True,
            **score_options(args),
        )  # fmt: skip
    errors_table, rates_table, summary = comparison_table(results)
    if not json_to_stdout(args):
        print(errors_table + "\n\n" + rates_table)
    if args.json:
        emit_json(args.json, summary)
    if args.plot:
        from ..evaluation.plots import error_distributions_figure

        error_distributions_figure(args.plot, results)
        print(f"wrote {args.plot}")
    return 0
