"""`vkfpos demo`: the shipped networks on a held-out synthetic sequence."""

from ._common import add_filter_options, announce_compilation, filter_options


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "demo",
        help="run the shipped demo models on a held-out synthetic sequence",
        description="Render a held-out sequence of the demo scene, run the shipped ONNX models, filter and smooth, "
        "and print single-shot, RPR dead-reckoning, EKF and smoother errors. Writes trajectories (TUM), the "
        "predictions file, a figure and report.json into --out.",
    )
    parser.add_argument("--out", default="vkfpos-demo", metavar="DIR", help="output folder (default ./vkfpos-demo)")
    parser.add_argument("--frames", type=int, default=300, metavar="N", help="frames to render (default 300)")
    parser.add_argument("--seed", type=int, default=2026, metavar="S", help="trajectory seed (default 2026)")
    parser.add_argument("--models", metavar="DIR", help="models to use instead of the shipped ones")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_filter_options(parser)
    parser.set_defaults(run=run)


def run(args):
    from ..demo import run_demo

    announce_compilation()
    report = run_demo(
        args.out, models=args.models, frames=args.frames, seed=args.seed, options=filter_options(args),
        progress=not args.quiet,
    )  # fmt: skip
    print("\n".join(report["consistency"]))
    print()
    print(report["table"])
    print(f"\nwrote {args.out}/: {' '.join(report['files'])}")
    return 0
