"""`vkfpos eval`: errors of an estimate against ground truth (paper metrics, ATE, RPE)."""

from .._files import check_outputs
from ..errors import InputError
from ._common import add_json_option, emit_json, json_file, json_to_stdout, table
from ._io_options import GT_HELP, add_association_options, add_score_options, read_inputs, score_options


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "eval",
        help="errors of an estimated trajectory against ground truth",
        description="Median/mean/RMSE/max translation (m) and rotation (deg) errors as the papers report "
        "them, ATE, RPE and success rates, with the definitions of evo's APE (trans_part, angle_deg) and RPE.",
    )
    parser.add_argument("estimate", metavar="EST", help="estimated trajectory (TUM, KITTI, EuRoC, CSV or .npz)")
    parser.add_argument("ground_truth", metavar="GT", nargs="?", help=GT_HELP + " (or --gt GT)")
    parser.add_argument("--gt", dest="gt_flag", metavar="GT", help="the ground truth, as the positional GT")
    parser.add_argument("--align", choices=("none", "se3", "sim3"), default="none", help="alignment (default none)")
    parser.add_argument("--n-align", type=int, metavar="N", help="align on the first N matched poses only")
    parser.add_argument("--rpe-delta", type=float, default=1, metavar="N", help="RPE pair spacing (default 1)")
    parser.add_argument(
        "--rpe-unit", choices=("frames", "m"), default="frames", help="unit of --rpe-delta (default frames)"
    )
    add_json_option(parser, "the summary")
    parser.add_argument(
        "-o",
        "--output",
        "--save-results",
        dest="save_results",
        metavar="RES.json|RES.npz",
        help="write everything for `vkfpos compare`: per-frame errors, the aligned estimate, the alignment, "
        "the settings and the version (--save-results: the older spelling, kept as an alias)",
    )
    add_score_options(parser)
    add_association_options(parser)
    parser.set_defaults(run=run)


def run(args):
    import math
    import sys
    from pathlib import Path

    from ..evaluation.reports import evaluate, save_results

    if (args.ground_truth is None) == (args.gt_flag is None):
        raise InputError("give the ground truth once: `vkfpos eval EST GT` or `vkfpos eval EST --gt GT`")
    args.ground_truth = args.ground_truth or args.gt_flag
    inputs = [("EST", args.estimate), ("GT", args.ground_truth)]
    inputs += [("--gt-times", args.gt_times), ("--est-times", args.est_times)]
    check_outputs(inputs, [("--json", json_file(args.json)), ("-o", args.save_results)])
    if args.save_results and Path(args.save_results).suffix.lower() not in (".json", ".npz"):
        raise InputError(f"{args.save_results} (-o): saved results are .json or .npz")
    (estimate,), gt = read_inputs(args, [args.estimate], args.ground_truth)
    whole = args.rpe_unit == "frames" and math.isfinite(args.rpe_delta) and args.rpe_delta == int(args.rpe_delta)
    delta = int(args.rpe_delta) if whole else args.rpe_delta
    result = evaluate(
        estimate,
        gt,
        align=args.align,
        max_diff=args.t_max_diff,
        offset=args.t_offset,
        rpe_delta=delta,
        rpe_unit=args.rpe_unit,
        n_align=args.n_align,
        per_frame=bool(args.save_results),
        **score_options(args),
    )
    if not json_to_stdout(args):
        _print_report(result, estimate, gt, args)
    summary = {k: v for k, v in result.items() if k not in ("per_frame", "alignment_transform", "aligned_estimate")}
    if args.save_results:
        settings = {k: getattr(args, k) for k in ("estimate", "ground_truth", "align", "n_align", "rpe_delta")}
        settings.update(rpe_unit=args.rpe_unit, t_max_diff=args.t_max_diff, t_offset=args.t_offset)
        save_results(args.save_results, result, settings)
        print(f"wrote {args.save_results}", file=sys.stderr if json_to_stdout(args) else sys.stdout)
    if args.json:
        emit_json(args.json, summary)
    return 0


def _print_report(result, estimate, gt, args):
    """The report's tables and lines: the errors, ATE, RPE, success rates and the calibration."""
    import math

    t, r = result["translation_m"], result["rotation_deg"]
    print(
        f"{result['frames']} matched frames (of {len(estimate)} estimated, {len(gt)} ground truth), align {args.align}"
    )
    if result["missing"]:
        counted = "counted as failures" if result["missing_are_failures"] else "not counted (a preset counts them)"
        print(f"{result['missing']} frame(s) of the ground truth without an estimate: {counted}")
    if result["median"] == "upper":
        print("medians: the upper median, sorted[N // 2]")
    rows = [
        ("translation (m)", *(f"{t[k]:.4f}" for k in ("median", "mean", "rmse", "max"))),
        ("rotation (deg)", *(f"{r[k]:.3f}" for k in ("median", "mean", "rmse", "max"))),
    ]
    print(table(("error", "median", "mean", "rmse", "max"), rows))
    print(f"\nATE RMSE: {result['ate_rmse_m']:.4f} m")
    rpe_t, rpe_r = result["rpe_translation_m"]["rmse"], result["rpe_rotation_deg"]["rmse"]
    rpe = (f"translation RMSE {rpe_t:.4f} m, rotation RMSE {rpe_r:.3f} deg" if math.isfinite(rpe_t)
           else f"no pair of matched frames that far apart ({result['frames']} matched)")  # fmt: skip
    print(f"RPE (delta {args.rpe_delta:g} {args.rpe_unit}): {rpe}")
    print("success rates: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in result["success_rates"].items()))
    if "calibration" in result:
        c = result["calibration"]
        regions = ", ".join(
            f"{k} {100 * v['observed']:.1f} % (ideal {100 * v['ideal']:.1f} %)" for k, v in c["regions"].items()
        )
        print(f"calibration: mean NEES {c['mean_nees']:.2f} (ideal 6); inside {regions}")
    elif args.align == "sim3" and estimate.covs is not None:
        print("calibration: not computed, the covariances do not carry over a scale alignment (use se3)")
