"""`vkfpos calibrate`: fit variance scales of the networks against ground truth."""


def add_parser(subparsers):
    from ..calibration import DEFAULT_HORIZON

    parser = subparsers.add_parser(
        "calibrate",
        help="fit APR/RPR variance scale factors against gt_pose",
        description="Fit factors on the APR and RPR variances so that their errors against gt_pose are "
        "chi-square distributed (median NEES; the RPR chained over --horizon frames, as the filter uses it), "
        "and report the EKF's NEES and median errors with and without them (noise fixed). The factors are "
        "suggested for `vkfpos filter --noise fixed --apr-scale --rpr-scale` only where they help.",
    )
    parser.add_argument("predictions", metavar="PRED.npz", help="predictions file with gt_pose")
    parser.add_argument("--per-block", action="store_true", help="fit translation and rotation factors separately")
    parser.add_argument(
        "--horizon",
        type=int,
        default=DEFAULT_HORIZON,
        metavar="H",
        help=f"frames the RPR is chained over for its fit (1: frame by frame; default {DEFAULT_HORIZON})",
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(run=run)


def _scale_text(scale):
    return f"{scale:.4g}" if isinstance(scale, float) else ",".join(f"{s:.4g}" for s in scale)


def run(args):
    import json

    from ..calibration import calibrate
    from ..predictions import load_predictions
    from ._common import table

    result = calibrate(load_predictions(args.predictions), per_block=args.per_block, horizon=args.horizon)
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
        return 0

    def errors(e):
        return f"{e[0]:.3f} m / {e[1]:.2f} deg"

    rows = [
        ("APR", _scale_text(result.apr_scale), f"{result.apr_nees_before:.2f}", f"{result.apr_nees_after:.2f}", ""),
        (
            f"RPR (chained over {result.horizon})",
            _scale_text(result.rpr_scale),
            f"{result.rpr_nees_before:.2f}",
            f"{result.rpr_nees_after:.2f}",
            "",
        ),
        (
            "EKF",
            "",
            f"{result.filter_nees_before:.2f}",
            f"{result.filter_nees_after:.2f}",
            f"{errors(result.filter_error_before)} -> {errors(result.filter_error_after)}",
        ),
    ]
    headers = ("", "variance scale", "mean NEES before", "mean NEES after (ideal 6)", "EKF median error")
    print(table(headers, rows))
    if result.helps:
        print(
            f"\nvkfpos filter {args.predictions} -o OUT.tum --noise fixed --apr-scale {_scale_text(result.apr_scale)} "
            f"--rpr-scale {_scale_text(result.rpr_scale)}"
        )
    else:
        worse = [] if result.nees_closer else [
            f"its mean NEES moves away from 6 ({result.filter_nees_before:.2f} -> {result.filter_nees_after:.2f})"
        ]  # fmt: skip
        if not result.error_kept:
            worse.append(f"its median error grows ({errors(result.filter_error_before)} -> "
                         f"{errors(result.filter_error_after)})")  # fmt: skip
        print(f"\nnot suggested: with these factors {' and '.join(worse)}; keep the networks' variances or try "
              "another --horizon")  # fmt: skip
    return 0
