"""`vkfpos compare`: a paper-style table of several estimates against one ground truth."""

from pathlib import Path


def add_parser(subparsers):
    from ._io_options import GT_HELP, add_association_options

    parser = subparsers.add_parser(
        "compare",
        help="paper-style Markdown table of several estimates",
        description="Median and mean translation (m) and rotation (deg) errors of each estimate against the "
        "ground truth, as a Markdown table.",
    )
    parser.add_argument("ground_truth", metavar="GT", help=GT_HELP)
    parser.add_argument("estimates", metavar="EST", nargs="+", help="estimated trajectories")
    parser.add_argument("--names", nargs="+", metavar="NAME", help="method names (default: file names)")
    parser.add_argument("--align", choices=("none", "se3", "sim3"), default="none", help="alignment (default none)")
    add_association_options(parser)
    parser.set_defaults(run=run)


def run(args):
    from ..errors import InputError
    from ..evaluation import evaluate, paper_table
    from ._io_options import read_inputs

    names = args.names or [Path(p).stem for p in args.estimates]
    if len(names) != len(args.estimates):
        raise InputError(f"--names gives {len(names)} names for {len(args.estimates)} estimates")
    estimates, gt = read_inputs(args, args.estimates, args.ground_truth)
    results = {
        name: evaluate(est, gt, align=args.align, max_diff=args.t_max_diff, offset=args.t_offset)
        for name, est in zip(names, estimates, strict=True)
    }
    print(paper_table(results))
    return 0
