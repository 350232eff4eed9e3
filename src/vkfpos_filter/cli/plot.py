"""`vkfpos plot`: a figure of one or several estimates against ground truth."""

from .._files import check_outputs
from ..errors import InputError
from ._common import add_rerun_option, check_rerun
from ._io_options import GT_HELP, add_association_options, read_inputs


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "plot",
        help="figure: trajectories, errors over time, calibration",
        description="Top view of the estimates against the ground truth (start and end marked; 2-sigma "
        "ellipses for estimates with covariances: .npz files or --cov), translation and rotation errors over "
        "time with the predicted sigma, and the calibration curves (or the error CDFs). "
        "`vkfpos plot EST GT -o FIG` and `vkfpos plot EST [EST ...] --gt GT -o FIG` both work.",
    )
    parser.add_argument("paths", nargs="+", metavar="EST", help="estimated trajectories (then GT, without --gt)")
    parser.add_argument("--gt", metavar="GT", help=GT_HELP)
    parser.add_argument("-o", "--output", required=True, metavar="FIG", help="figure to write (.png, .pdf, .svg, ...)")
    parser.add_argument(
        "--names", nargs="+", metavar="NAME", help="legend names of the estimates (default: file names)"
    )
    parser.add_argument(
        "--align", choices=("none", "se3", "sim3"), default="none", help="align each estimate first (default none)"
    )
    parser.add_argument(
        "--plane",
        choices=("auto", "xy", "xz", "yz"),
        default="auto",
        help="plane of the top view (default auto: orthogonal to the ground truth's least spread)",
    )
    parser.add_argument("--color-error", action="store_true", help="colour the first path by its translation error")
    parser.add_argument("--cov", metavar="EST.npz", help="covariances of the first estimate (from `filter --save-npz`)")
    add_association_options(parser)
    add_rerun_option(parser)
    parser.set_defaults(run=run)


def _covariances_of(path, estimate):
    """The `cov` of an .npz trajectory on the estimate's timestamps."""
    from ..data.trajectory_io import associate, read_trajectory

    with_cov = read_trajectory(path, "npz")
    if with_cov.covs is None:
        raise InputError(f"{path}: holds no `cov` key")
    i, j = associate(estimate, with_cov, max_diff=1e-6, names=("EST", path))
    if len(i) != len(estimate):
        raise InputError(f"{path}: its timestamps do not match those of the estimate")
    return with_cov.covs[j]


def run(args):
    from pathlib import Path

    from ..data.trajectory_io import associate
    from ..evaluation.metrics import align
    from ..evaluation.plots import Matched, check_figure_path, report_figure

    estimates_paths, gt_path = (args.paths, args.gt) if args.gt else (args.paths[:-1], args.paths[-1])
    if not estimates_paths:
        raise InputError("give at least one estimate and the ground truth (EST GT, or EST ... --gt GT)")
    names = args.names or [Path(p).stem for p in estimates_paths]
    if len(names) != len(estimates_paths):
        raise InputError(f"--names gives {len(names)} names for {len(estimates_paths)} estimates")
    inputs = [("EST", p) for p in estimates_paths] + [("GT", gt_path), ("--cov", args.cov)]
    inputs += [("--gt-times", args.gt_times), ("--est-times", args.est_times)]
    check_outputs(inputs, [("-o", args.output)])
    check_figure_path(args.output)
    check_rerun(args.rerun, inputs, [("-o", args.output)])
    estimates, gt = read_inputs(args, estimates_paths, gt_path)
    if args.cov:
        estimates[0].covs = _covariances_of(args.cov, estimates[0])
    matched, frames = [], []
    for name, path, estimate in zip(names, estimates_paths, estimates, strict=True):
        i_gt, i_est = associate(
            gt, estimate, max_diff=args.t_max_diff, offset=args.t_offset, names=(f"GT {gt_path}", f"EST {path}")
        )
        poses = align(estimate.poses[i_est], gt.poses[i_gt], args.align)
        covs = None if estimate.covs is None or args.align == "sim3" else estimate.covs[i_est]  # SE(3): unchanged
        matched.append(Matched(name, gt.timestamps[i_gt], poses, gt.poses[i_gt], covs))
        frames.append(i_gt)
    report_figure(args.output, gt.poses, matched, plane=args.plane, color_error=args.color_error, title=None)
    counts = ", ".join(f"{m.name} {len(m.timestamps)}" for m in matched)
    print(f"wrote {args.output} (matched frames: {counts})")
    if args.rerun:
        _record(args.rerun, gt, matched, frames)
    return 0


def _record(target, gt, matched, frames):
    """Each estimate on the ground truth's frames (as matched), and the ground truth."""
    from ..data.trajectory import Trajectory
    from ..evaluation.recording import Recorder

    start = gt.timestamps[0]
    with Recorder(target) as recorder:
        recorder.trajectory("ground_truth", gt, start=start)
        for index, (m, i) in enumerate(zip(matched, frames, strict=True)):
            estimate = Trajectory(m.timestamps, m.poses, m.covs)
            recorder.trajectory(m.name, estimate, index, Trajectory(m.timestamps, m.reference), frames=i, start=start)
    print(f"recorded {target} (open it with `vkfpos view {target}`)")
