"""`vkfpos odometry`: relative poses from the frames' geometry (RGB-D, else monocular), joined to your APR's
predictions."""

from .._files import check_outputs
from ..errors import InputError
from ._common import (
    add_camera_options,
    add_max_speed_option,
    missing_steps_line,
    monocular_line,
    require_npz,
    with_camera,
)


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "odometry",
        help="relative poses from the frames' geometry, joined to a predictions file of your APR",
        description="Compute each step's relative pose from the images of INPUT and their depth (one RGB-D "
        "sequence: 7-Scenes-style frame-XXXXXX.depth.png, TUM RGB-D's depth.txt, or an image folder or video with "
        "--depth; without depth, the monocular RPR: the rotation alone) and write --apr's predictions with "
        "those relative poses as the RPR (steps geometry cannot answer marked missing: the filter bridges "
        "them). No network runs. Filter the result with `vkfpos filter`.",
    )
    parser.add_argument("input", metavar="INPUT", help="one sequence (a dataset sequence, an image folder, a video)")
    parser.add_argument("--apr", required=True, metavar="PRED.npz",
                        help="predictions of your APR on the same frames (timestamps in the same order)")  # fmt: skip
    parser.add_argument("-o", "--output", required=True, metavar="OUT.npz", help="predictions file to write")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_camera_options(parser, use="for the geometric RPR")
    add_max_speed_option(parser)
    parser.set_defaults(run=run)


def run(args):
    import sys

    import numpy as np

    from ..data.predictions import load_predictions, save_predictions
    from ..datasets import open_sequence
    from ..vision.odometry import with_geometric_rpr

    inputs = [("INPUT", args.input), ("--apr", args.apr), ("--depth", args.depth)]
    check_outputs(inputs, [("-o", args.output)])
    require_npz(args.output, "-o", "the joined predictions file")
    theirs = load_predictions(args.apr)
    (sequence,) = with_camera(args, [open_sequence(args.input)])
    if sequence.intrinsics is None:
        raise InputError(f"{args.input}: no intrinsics (see --intrinsics)")
    if not sequence.has_depth:
        print(monocular_line(sequence.name), file=sys.stderr)
    if len(sequence) != len(theirs) or not np.allclose(sequence.timestamps, theirs.timestamps, rtol=0, atol=1e-3):
        raise InputError(f"{args.apr}: {len(theirs)} frames whose timestamps are not the {len(sequence)} frames of "
                         f"{args.input}; the APR's predictions must be of the same frames, in order")  # fmt: skip
    reasons = {}

    def seen(k, motion):
        if not motion.valid:
            reasons[k - 1] = motion.reason

    joined = with_geometric_rpr(theirs, sequence, progress=not args.quiet, on_pair=seen, max_speed=args.max_speed)
    save_predictions(args.output, joined)
    if reasons:
        print(missing_steps_line(sequence.name, reasons), file=sys.stderr)
    valid = joined.rpr_valid
    missing = int((~valid).sum())
    print(f"{sequence.name}: {len(valid)} steps, {missing} without a geometric motion (the filter bridges them); "
          f"wrote {args.output} (`vkfpos filter {args.output} -o OUT.tum`)")  # fmt: skip
    return 0
