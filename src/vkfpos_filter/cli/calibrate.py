"""`vkfpos calibrate`: fit variance scales of the networks against ground truth."""

from .._files import check_outputs
from ..errors import InputError
from ._common import add_json_option, emit_json, json_file, table


def add_parser(subparsers):
    from ..workflows.calibration import DEFAULT_HORIZON

    parser = subparsers.add_parser(
        "calibrate",
        help="fit APR/RPR variance scale factors against gt_pose",
        description="Fit factors on the APR and RPR variances so that their errors against gt_pose are "
        "chi-square distributed (median NEES; the RPR chained over --horizon frames, as the filter uses it), "
        "and report the EKF's NEES and median errors with and without them (noise fixed). The factors are "
        "suggested for `vkfpos filter --noise fixed --apr-scale --rpr-scale` only where they help. With "
        "--search-rpr, instead: the factors on the RPR's variances that put the EKF furthest ahead of the APR "
        "alone over one or more files (choose on validation files, judge on others).",
    )
    parser.add_argument("predictions", metavar="PRED.npz", nargs="+", help="predictions file(s) with gt_pose")
    parser.add_argument(
        "--search-rpr",
        action="store_true",
        help="search (translation, rotation) factors on the RPR's variances by the EKF's median errors against "
        "the APR alone's (the worse of the two, averaged over the files)",
    )
    parser.add_argument("--per-block", action="store_true", help="fit translation and rotation factors separately")
    parser.add_argument(
        "--horizon",
        type=int,
        default=DEFAULT_HORIZON,
        metavar="H",
        help=f"frames the RPR is chained over for its fit (1: frame by frame; default {DEFAULT_HORIZON})",
    )
    add_json_option(parser, "the fit")
    parser.add_argument("--quiet", action="store_true", help="print the table alone, without the suggestion")
    parser.set_defaults(run=run)


def _scale_text(scale):
    return f"{scale:.4g}" if isinstance(scale, float) else ",".join(f"{s:.4g}" for s in scale)


def run(args):
    from ..data.predictions import load_predictions
    from ..workflows.calibration import calibrate

    check_outputs([("PRED.npz", path) for path in args.predictions], [("--json", json_file(args.json))])
    if args.search_rpr:
        return _search(args)
    if len(args.predictions) > 1:
        raise InputError(f"calibrate fits one file, got {len(args.predictions)}; --search-rpr takes several")
    result = calibrate(load_predictions(args.predictions[0]), per_block=args.per_block, horizon=args.horizon)
    if args.json:
        emit_json(args.json, result.as_dict())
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
    if args.quiet:
        return 0
    if result.helps:
        print(
            f"\nvkfpos filter {args.predictions[0]} -o OUT.tum --noise fixed "
            f"--apr-scale {_scale_text(result.apr_scale)} --rpr-scale {_scale_text(result.rpr_scale)}"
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


#: Rows of the search's table besides the networks' own variances.
SEARCH_ROWS = 5


def _search(args):
    from ..data.predictions import load_predictions
    from ..workflows.calibration import search_rpr_scale

    ranked = search_rpr_scale([load_predictions(path) for path in args.predictions])
    given = next(row for row in ranked if row.rpr_scale == (1.0, 1.0))
    best = ranked[0]
    if args.json:
        emit_json(args.json, {"ranked": [row._asdict() for row in ranked], "best": best._asdict()})
        return 0
    n = len(args.predictions)
    rows = [
        (_scale_text(row.rpr_scale), f"{row.score:+.4f}", f"{row.ahead} of {n}", _scale_text(row.largest))
        for row in ranked[:SEARCH_ROWS] + ([given] if given not in ranked[:SEARCH_ROWS] else [])
    ]
    headers = ("RPR variance factors", "mean worse log ratio to the APR", "both medians ahead", "largest ratios")
    print(table(headers, rows))
    if args.quiet:
        return 0
    if best.score < given.score:
        print(f"\nvkfpos filter PRED.npz -o OUT.tum --noise fixed --rpr-scale {_scale_text(best.rpr_scale)}")
        print(f"(chosen on these {n} file(s): judge it on others)")
    else:
        print("\nnot suggested: no factors put the EKF further ahead of the APR than the networks' variances")
    return 0
