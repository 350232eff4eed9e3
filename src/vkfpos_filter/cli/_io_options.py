"""Trajectory input options shared by `eval`, `plot` and `compare`."""

from ..data.trajectory_io import FORMATS

GT_HELP = "ground truth: a trajectory file, a predictions file (its gt_pose) or a dataset sequence folder"


def add_association_options(parser):
    group = parser.add_argument_group("association")
    group.add_argument(
        "--t-max-diff", type=float, default=0.01, metavar="S", help="max time difference in s (default 0.01)"
    )
    group.add_argument(
        "--t-offset", type=float, default=0.0, metavar="S", help="s added to the estimate's times (default 0)"
    )
    group.add_argument("--format", choices=FORMATS, help="format of the estimate(s) (default: detected)")
    group.add_argument("--gt-format", choices=FORMATS, help="format of the ground truth (default: detected)")
    group.add_argument("--gt-times", metavar="FILE", help="timestamps file of a KITTI ground truth")
    group.add_argument("--est-times", metavar="FILE", help="timestamps file of a KITTI estimate")


def add_score_options(parser):
    """--thresholds and --median: how the success rates and the medians are scored."""
    from ..evaluation.thresholds import MEDIANS, THRESHOLD_PRESETS

    parser.add_argument(
        "--thresholds", metavar="PRESET|M,DEG;...",
        help=f"success-rate thresholds: a benchmark's ({', '.join(THRESHOLD_PRESETS)}: compared with <, frames of the "
        "ground truth without an estimate counted as failures) or a list such as '0.05,5;0.1,10' (<=); default "
        "0.05,5;0.25,2;0.5,5;5,10",
    )  # fmt: skip
    parser.add_argument(
        "--median", choices=MEDIANS, default="numpy",
        help="numpy's median (default) or the upper one, sorted[N // 2], as ACE and DSAC* report it",
    )  # fmt: skip


def score_options(args):
    """evaluate()'s ``thresholds`` and ``median`` keywords from --thresholds and --median."""
    from ..evaluation.thresholds import DEFAULT_THRESHOLDS

    return {"thresholds": args.thresholds or DEFAULT_THRESHOLDS, "median": args.median}


def read_inputs(args, estimate_paths, gt_path):
    """The estimates (trajectory files) and the ground truth (a trajectory file, a predictions file's
    ``gt_pose`` or a dataset sequence folder)."""
    from ..data.trajectory_io import read_trajectory
    from ..evaluation.reports import read_reference

    gt = read_reference(gt_path, args.gt_format, times=args.gt_times)
    estimates = [read_trajectory(path, args.format, times=args.est_times) for path in estimate_paths]
    return estimates, gt
