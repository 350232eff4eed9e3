"""`vkfpos demo`: the shipped networks on a held-out synthetic sequence."""

from ..errors import InputError
from ._common import (
    MODELS_HELP,
    MODELS_METAVAR,
    ConsistencyReport,
    add_filter_options,
    add_rerun_option,
    announce_compilation,
    filter_options,
    models_argument,
)


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "demo",
        help="run the shipped demo models on a held-out synthetic sequence",
        description="Render a held-out sequence of the demo scene, run the shipped ONNX models, filter and smooth "
        "with the learned RPR (the paper's system) and with the geometric RPR of the rendered depth, and print "
        "the errors of each method (-v before the verb: also what the filter knows of its uncertainty). Writes "
        "trajectories (TUM), the predictions files, a figure and report.json into --out.",
    )
    parser.add_argument("--out", default="vkfpos-demo", metavar="DIR", help="output folder (default ./vkfpos-demo)")
    parser.add_argument("--frames", type=int, default=300, metavar="N", help="frames to render (default 300)")
    parser.add_argument("--seed", type=int, default=2026, metavar="S", help="trajectory seed (default 2026)")
    parser.add_argument("--models", type=models_argument, metavar=MODELS_METAVAR,
                        help="models to use instead of the shipped demo-room ones (" + MODELS_HELP + ")")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_rerun_option(parser, stream=True)
    add_filter_options(parser)
    parser.set_defaults(run=run)


def run(args):
    from ..workflows.demo import run_demo

    if args.rerun is not None:  # the SDK before any work; run_demo checks the file against its outputs
        from ..evaluation.recording import require_rerun

        if not args.rerun.strip():
            raise InputError("--rerun '': expected a .rrd file name or a viewer URL")
        require_rerun()
    announce_compilation()
    report = run_demo(
        args.out, models=args.models, frames=args.frames, seed=args.seed, options=filter_options(args),
        progress=not args.quiet, rerun=args.rerun,
    )  # fmt: skip
    consistency = ConsistencyReport("demo", args.verbose)
    consistency.add(report["consistency"])
    consistency.close()
    if args.verbose:
        print()
    print(report["table"])
    methods = report["methods"]
    apr = methods["single_shot"]
    for name, what in (("ekf", "the paper's system (learned RPR)"), ("ekf_geometric", "the geometric RPR")):
        t, r = (methods[name][k]["median"] / apr[k]["median"] for k in ("translation_m", "rotation_deg"))
        print(f"EKF with {what}: {t:.2f} x the APR alone's median translation error, {r:.2f} x its rotation")
    print(f"(on this one trajectory of {args.frames} frames, seed {args.seed}; the README's figures are medians over "
          "ten fresh ones: benchmarks/RESULTS.md)")  # fmt: skip
    if report["bridged"]:
        print(f"{report['bridged']} step(s) where geometry could not answer were bridged by the motion prior")
    print(f"\nwrote {args.out}/: {' '.join(report['files'])}")
    if args.rerun:
        print(f"recorded {args.rerun} (open it with `vkfpos view {args.rerun}`)")
    return 0
