"""`vkfpos plot`: a figure of an estimate against ground truth."""


def add_parser(subparsers):
    from ._io_options import GT_HELP, add_association_options

    parser = subparsers.add_parser(
        "plot",
        help="figure: top view, errors over time, calibration",
        description="Top view of the estimate against the ground truth (2-sigma ellipses with --cov), "
        "translation and rotation errors over time with the predicted sigma, and the calibration curve.",
    )
    parser.add_argument("estimate", metavar="EST", help="estimated trajectory")
    parser.add_argument("ground_truth", metavar="GT", help=GT_HELP)
    parser.add_argument(
        "-o", "--output", required=True, metavar="FIG.png", help="figure to write (.png, .pdf, .svg, ...)"
    )
    parser.add_argument("--plane", choices=("xy", "xz", "yz"), default="xy", help="plane of the top view")
    parser.add_argument("--cov", metavar="EST.npz", help="covariances (from `vkfpos filter --save-npz`)")
    add_association_options(parser)
    parser.set_defaults(run=run)


def run(args):
    from ..errors import InputError
    from ..plots import check_figure_path, report_figure
    from ..trajectory_io import associate, read_trajectory
    from ._common import refuse_overwrites
    from ._io_options import read_inputs

    inputs = [("EST", args.estimate), ("GT", args.ground_truth), ("--cov", args.cov)]
    inputs += [("--gt-times", args.gt_times), ("--est-times", args.est_times)]
    refuse_overwrites(inputs, [("-o", args.output)])
    check_figure_path(args.output)
    (estimate,), gt = read_inputs(args, [args.estimate], args.ground_truth)
    covs = None
    if args.cov:
        with_cov = read_trajectory(args.cov, "npz")
        if with_cov.covs is None:
            raise InputError(f"{args.cov}: holds no `cov` key")
        if len(with_cov) != len(estimate) or not (with_cov.timestamps == estimate.timestamps).all():
            i, j = associate(estimate, with_cov, max_diff=1e-6)
            if len(i) != len(estimate):
                raise InputError(f"{args.cov}: its timestamps do not match those of {args.estimate}")
            covs = with_cov.covs[j]
        else:
            covs = with_cov.covs
    i_gt, i_est = associate(gt, estimate, max_diff=args.t_max_diff, offset=args.t_offset, names=("GT", "EST"))
    report_figure(
        args.output,
        gt.timestamps[i_gt],
        estimate.poses[i_est],
        gt.poses[i_gt],
        covs=None if covs is None else covs[i_est],
        plane=args.plane,
        title=args.estimate,
    )
    print(f"wrote {args.output} ({len(i_gt)} matched frames)")
    return 0
