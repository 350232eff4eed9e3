"""`vkfpos quantize`: static int8 quantization of a model set's image networks."""

import sys

from .._files import check_outputs
from ._common import MODELS_HELP, add_json_option, emit_json, json_file, json_to_stdout, models_argument


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "quantize",
        help="int8 copy of a model set (encoder or full models), with a report of speed and change",
        description="Quantize the image models of MODELS (the encoder, or the full APR and RPR) to int8 with "
        "onnxruntime's static quantization, calibrated on frames spread over the sequences of DATASET, "
        "preprocessed as each model declares; heads are copied. "
        "Writes OUT (a new folder) with the metadata kept, and reports the speed "
        "per frame, the feature cosine, the change in the APR's poses and the RPR's steps (and the APR's and "
        "the EKF's errors, with ground truth).",
    )
    parser.add_argument("models", type=models_argument, metavar="MODELS", help=MODELS_HELP)
    parser.add_argument("-o", "--output", required=True, metavar="OUT", help="folder to write (new or empty)")
    parser.add_argument(
        "--calibration", required=True, metavar="DATASET", help="frames to calibrate on: anything open_dataset reads"
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=64,
        metavar="N",
        help="calibration frames, spread evenly over the sequences end to end (default 64)",
    )
    parser.add_argument(
        "--split", choices=("train", "test"), help="calibrate on this split of DATASET only (default: every sequence)"
    )
    granularity = parser.add_mutually_exclusive_group()
    granularity.add_argument(
        "--per-channel", dest="per_channel", action="store_true", default=True, help="per-channel weights (default)"
    )
    granularity.add_argument(
        "--per-tensor", dest="per_channel", action="store_false", help="per-tensor weights (default: per channel)"
    )
    parser.add_argument(
        "--operators", choices=("trunk", "all"), default="trunk",
        help="quantize the convolutional trunk (default: the convolutions and the Relu/Add/MaxPool between "
        "them, less those on the image) or every operator onnxruntime can (faster, larger changes)",
    )  # fmt: skip
    parser.add_argument(
        "--format", choices=("qoperator", "qdq"), default="qoperator",
        help="qoperator (default: QLinearConv with asymmetric weights, the faster form on CPUs with VNNI) "
        "or qdq (QuantizeLinear/DequantizeLinear pairs, symmetric weights: for TensorRT or OpenVINO)",
    )  # fmt: skip
    add_json_option(parser, "the report")
    parser.add_argument("--quiet", action="store_true", help="print only warnings and what was written")
    parser.set_defaults(run=run)


def run(args):
    from ..datasets import open_dataset
    from ..workflows.quantization import quantize_models

    check_outputs([("MODELS", args.models), ("--calibration", args.calibration)], [("--json", json_file(args.json))])
    sequences = open_dataset(args.calibration, args.split)
    what = f"{'the convolutional trunk' if args.operators == 'trunk' else 'every operator'}, {args.format}"
    over = sequences[0].name if len(sequences) == 1 else f"{len(sequences)} sequences of {args.calibration}"
    count = min(args.frames, sum(len(q) for q in sequences))
    say = (lambda *_, **__: None) if args.quiet or json_to_stdout(args) else print
    say(f"quantizing the image models of {args.models} ({what}) on {count} frames spread over {over} "
        "(a paper-size encoder takes about a minute)", flush=True)  # fmt: skip
    report = quantize_models(args.models, args.output, sequences, frames=args.frames, per_channel=args.per_channel,
                             operators=args.operators, format=args.format)  # fmt: skip
    for name, entry in report["models"].items():
        cosine = f", feature cosine {entry['feature_cosine']:.5f}" if "feature_cosine" in entry else ""
        say(
            f"{name}: {entry['fp32_ms_per_frame']:.2f} -> {entry['int8_ms_per_frame']:.2f} ms a frame "
            f"({entry['speedup']:.2f}x){cosine}"
        )
        if entry["speedup"] < 1.0:
            print(f"warning: {name}: int8 ran slower than fp32 on this CPU; keep the float model here (int8 pays on "
                  "larger networks, and most on CPUs with VNNI int8 dot products)")  # fmt: skip
    say(f"on the first {report['report_frames']} frames of {sequences[0].name}:")
    say(f"APR poses change by {report['apr_change_m']:.4f} m / {report['apr_change_deg']:.3f} deg (medians)")
    if "rpr_change_m" in report:
        say(f"RPR steps change by {report['rpr_change_m']:.5f} m / {report['rpr_change_deg']:.4f} deg (medians; "
              f"{100 * report['rpr_change_of_step']:.1f} % of the median step)")  # fmt: skip
    for key, what in (("apr_median_error_m", "APR"), ("ekf_median_error_m", "EKF")):
        if key in report:
            e = report[key]
            say(f"{what} median error: {e['fp32']:.4f} m (fp32), {e['int8']:.4f} m (int8)")
    print(f"wrote {args.output}", file=sys.stderr if json_to_stdout(args) else sys.stdout)
    if args.json:
        emit_json(args.json, report)
    return 0
