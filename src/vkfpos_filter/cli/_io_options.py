"""Trajectory input options shared by `eval`, `plot` and `compare`."""

from ..trajectory_io import FORMATS


def add_association_options(parser):
    group = parser.add_argument_group("association")
    group.add_argument("--t-max-diff", type=float, default=0.01, metavar="S", help="max time difference (0.01 s)")
    group.add_argument("--t-offset", type=float, default=0.0, metavar="S", help="offset added to the estimate's times")
    group.add_argument("--format", choices=FORMATS, help="format of the estimate(s) (default: detected)")
    group.add_argument("--gt-format", choices=FORMATS, help="format of the ground truth (default: detected)")
    group.add_argument("--gt-times", metavar="FILE", help="timestamps file of a KITTI ground truth")
    group.add_argument("--est-times", metavar="FILE", help="timestamps file of a KITTI estimate")


def read_inputs(args, estimate_paths, gt_path):
    from ..trajectory_io import read_trajectory

    gt = read_trajectory(gt_path, args.gt_format, times=args.gt_times)
    estimates = [read_trajectory(path, args.format, times=args.est_times) for path in estimate_paths]
    return estimates, gt
