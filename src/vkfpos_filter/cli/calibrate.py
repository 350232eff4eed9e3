"""`vkfpos calibrate`: fit variance scales of the networks against ground truth."""


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "calibrate",
        help="fit APR/RPR variance scale factors against gt_pose",
        description="Fit factors on the APR and RPR variances so that their errors against gt_pose are "
        "chi-square distributed (median NEES), and report the NEES before and after. Pass the factors to "
        "`vkfpos filter --apr-scale --rpr-scale`.",
    )
    parser.add_argument("predictions", metavar="PRED.npz", help="predictions file with gt_pose")
    parser.add_argument("--per-block", action="store_true", help="fit translation and rotation factors separately")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.set_defaults(run=run)


def _scale_text(scale):
    return f"{scale:.4g}" if isinstance(scale, float) else ",".join(f"{s:.4g}" for s in scale)


def run(args):
    import json

    from ..calibration import calibrate
    from ..predictions import load_predictions
    from ._common import table

    result = calibrate(load_predictions(args.predictions), per_block=args.per_block)
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
        return 0
    rows = [
        ("APR", _scale_text(result.apr_scale), f"{result.apr_nees_before:.2f}", f"{result.apr_nees_after:.2f}"),
        ("RPR", _scale_text(result.rpr_scale), f"{result.rpr_nees_before:.2f}", f"{result.rpr_nees_after:.2f}"),
        ("EKF", "", f"{result.filter_nees_before:.2f}", f"{result.filter_nees_after:.2f}"),
    ]
    print(table(("", "variance scale", "mean NEES before", "mean NEES after (ideal 6)"), rows))
    print(
        f"\nvkfpos filter {args.predictions} -o OUT.tum --apr-scale {_scale_text(result.apr_scale)} "
        f"--rpr-scale {_scale_text(result.rpr_scale)}"
    )
    return 0
