"""Pieces shared by the verbs: common options, tables, JSON output."""

import dataclasses
import math
import sys
from pathlib import Path

from ..errors import InputError
from ..fusion.options import ESTIMATORS, NOISE_MODES, FilterOptions


def add_filter_options(parser):
    """Options of the filter itself, shared by `filter`, `run` and `demo`; defaults from FilterOptions."""
    defaults = FilterOptions()
    group = parser.add_argument_group("filter")
    gate = group.add_mutually_exclusive_group()
    gate.add_argument(
        "--gate",
        type=float,
        default=defaults.gate,
        metavar="P",
        help=f"chi-square gate probability for APR updates (default {defaults.gate})",
    )
    gate.add_argument("--no-gate", action="store_true", help="accept every APR update")
    for name in ("apr", "rpr"):
        group.add_argument(
            f"--{name}-scale",
            type=scale_value,
            default=getattr(defaults, f"{name}_scale"),
            metavar="S",
            help=f"{name.upper()} variance factor: S or ST,SR (default {getattr(defaults, f'{name}_scale')})",
        )
    group.add_argument(
        "--noise",
        choices=NOISE_MODES,
        default=defaults.noise,
        help="adaptive: learn factors on the networks' covariances from the predictions (EM on the smoother; "
        "causal refits for the filter); fixed: take them as given, the paper's filter "
        f"(default {defaults.noise})",
    )
    group.add_argument(
        "--estimator", choices=ESTIMATORS, default=defaults.estimator, help="EKF (default) or filterpy UKF"
    )
    group.add_argument(
        "--iterations",
        type=int,
        default=defaults.iterations,
        metavar="N",
        help=f"update iterations (>1: iterated EKF; default {defaults.iterations})",
    )
    group.add_argument(
        "--reinit-after",
        type=int,
        default=defaults.reinit_after,
        metavar="K",
        help=f"re-initialize from the APR after K consecutive rejections (0: never; default {defaults.reinit_after})",
    )
    add_max_speed_option(group)


def add_max_speed_option(parser):
    """--max-speed: the fastest speed a geometric motion may imply (FilterOptions.max_speed)."""
    default = FilterOptions().max_speed
    parser.add_argument(
        "--max-speed", type=float, default=default, metavar="M",
        help=f"the fastest the camera moves (m/s): a geometric motion implying more is a missing step (default "
        f"{default:g}, a hand-held camera's; a robot or a car sets its own; inf: no bound)",
    )  # fmt: skip


def filter_options(args):
    """The FilterOptions of the parsed flags."""
    return FilterOptions(
        gate=None if args.no_gate else args.gate,
        reinit_after=args.reinit_after or None,
        iterations=args.iterations,
        apr_scale=args.apr_scale,
        rpr_scale=args.rpr_scale,
        estimator=args.estimator,
        noise=args.noise,
        max_speed=args.max_speed,
    )


def models_argument(text):
    """--models' value: a file or folder of ONNX models, or the short name of a shipped set ("demo")."""
    from ..networks.onnx_models import models_path

    return str(models_path(text))


#: The metavar and help of a --models flag.
MODELS_METAVAR = "DIR|demo"
MODELS_HELP = "a folder of .onnx models (or one model), or 'demo' for the shipped demo-room models"


def scale_value(text):
    """'2' -> 2.0 and '2,3' -> (2.0, 3.0) (translation, rotation)."""
    import argparse

    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected a number or two numbers 'ST,SR', got {text!r}") from error
    if len(values) not in (1, 2) or not all(v > 0 and math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected one or two positive numbers, got {text!r}")
    return values[0] if len(values) == 1 else values


def table(headers, rows):
    """A Markdown table with aligned columns."""
    cells = [list(map(str, headers))] + [[str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]

    def line(row):
        return "| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |"

    separator = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(cells[0]), separator] + [line(row) for row in cells[1:]])


def announce_compilation():
    """Print one line on stderr when the filter kernels are about to compile (then cached), once."""
    import sys

    from ..fusion import backends

    def announce():
        print("compiling the filter kernels once (15-30 s by the CPU; later runs load them)", file=sys.stderr,
              flush=True)  # fmt: skip

    backends.ANNOUNCE = announce


def add_camera_options(parser, use="for --rpr geometric"):
    """--intrinsics, --depth and --depth-scale: what the geometric RPR needs of an image folder or a video
    (``use``: what the help says they are for, in the verb's own flags)."""
    parser.add_argument(
        "--intrinsics",
        metavar="FX,FY,CX,CY|FILE",
        help="the camera's pinhole intrinsics (pixels), or an OpenCV calibration file (with the lens "
        f"distortion, which the geometric RPR takes out), {use} on an image folder or a video (or to replace a "
        "dataset's)",
    )
    parser.add_argument(
        "--depth",
        metavar="DIR",
        help="an image folder's or a video's depth images (16-bit PNG, one a frame, matched by name or else in "
        f"order), {use}",
    )
    parser.add_argument(
        "--depth-scale", type=float, metavar="S",
        help=f"--depth's image values per metre (default {DEPTH_SCALE:g}: millimetres; TUM RGB-D's are 5000); "
        "a dataset's own depth has its dataset's scale",
    )  # fmt: skip


#: --depth's values per metre where --depth-scale is not given: millimetres.
DEPTH_SCALE = 1000.0


def require_npz(path, flag, what):
    """An InputError unless ``path`` (given as ``flag``) is an .npz name (or a device or a pipe, written in
    place): ``what`` is an .npz file, and its name says so."""
    target = Path(path)
    if target.suffix.lower() != ".npz" and not (target.exists() and not target.is_file()):
        raise InputError(f"{path} ({flag}): {what} is an .npz file; give a name ending in .npz")


class ConsistencyReport:
    """The consistency lines of a verb's trajectories (:func:`vkfpos_filter.evaluation.reports.consistency_lines`):
    with -v each line, the warnings on stderr; without, only the warnings, merged by kind, one short line each
    on stderr (:meth:`close`)."""

    def __init__(self, verb, verbose):
        self.verb, self.verbose, self.warnings = verb, verbose, {}

    def add(self, lines):
        import sys

        for line in lines:
            if not line.startswith("warning: "):
                if self.verbose:
                    print(line)
                continue
            label, _, text = line[len("warning: ") :].partition(": ")
            self.warnings.setdefault(text, []).append(label)
            if self.verbose:
                print(f"vkfpos {self.verb}: {line}", file=sys.stderr)

    def close(self):
        """The merged warnings, one line a kind (where -v did not show each)."""
        import sys

        if self.verbose:
            return
        for text, labels in self.warnings.items():
            who = labels[0] if len(labels) == 1 else f"{labels[0]} and {len(labels) - 1} more"
            print(f"vkfpos {self.verb}: warning: {who}: {text} (see -v)", file=sys.stderr)


def monocular_line(name):
    """The line that says a sequence without depth gets the monocular geometric RPR."""
    return (f"{name}: no depth image for every frame, so the geometric RPR is monocular: the rotation from the "
            "images, the translation from the APR and a motion prior")  # fmt: skip


def missing_steps_line(name, reasons, shown=5):
    """One line naming the steps geometry could not answer and why (``reasons``: step k into frame k + 1 ->
    reason), the first ``shown`` of them; "" where there are none."""
    if not reasons:
        return ""
    steps = sorted(reasons)
    listed = "; ".join(f"{k} ({reasons[k]})" for k in steps[:shown])
    more = f"; and {len(steps) - shown} more" if len(steps) > shown else ""
    return f"{name}: {len(steps)} step(s) without a geometric motion, bridged by the motion prior: {listed}{more}"


def with_camera(args, sequences):
    """The sequences with --intrinsics and --depth applied (checked before any work)."""
    if args.intrinsics is not None:
        from ..vision.camera import read_calibration

        K, distortion = read_calibration(args.intrinsics)
        sequences = [dataclasses.replace(s, intrinsics=K, distortion=distortion) for s in sequences]
    if args.depth is None:
        if args.depth_scale is not None:
            own = [s.name for s in sequences if s.has_depth]
            raise InputError(
                f"--depth-scale applies to the depth images of --depth; {own[0]} has its own, at its dataset's "
                "fixed scale (TUM RGB-D 5000, 7-Scenes 1000)" if own else
                "--depth-scale applies to the depth images of --depth, which is not given"
            )  # fmt: skip
        return sequences
    scale = DEPTH_SCALE if args.depth_scale is None else args.depth_scale
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"--depth-scale must be positive and finite, got {scale}")
    folder = Path(args.depth)
    if not folder.is_dir() or len(sequences) != 1:
        raise InputError(f"--depth {folder}: expected the folder of an image folder's or a video's depth images")
    (sequence,) = sequences
    by_name = {p.name: p for p in folder.iterdir() if p.suffix.lower() == ".png"}
    if not by_name:
        others = sorted({p.suffix.lower() for p in folder.iterdir() if p.is_file() and p.suffix})
        found = f" (found {', '.join(others)} files)" if others else ""
        raise InputError(f"--depth {folder}: no .png depth images{found}; depth is read from 16-bit PNG only")
    paths = [by_name.get(p.name) for p in sequence.image_paths] if sequence.image_paths else [None]
    if None in paths:  # a video's frames, or names that differ: in order
        from ..datasets import natural_key

        paths = sorted(by_name.values(), key=natural_key)
    return [sequence.with_depth(paths, scale)]


def add_rerun_option(parser, *, stream=False):
    """--rerun: record the run for the Rerun viewer (the [viewer] extra)."""
    where = " (or stream it to a running viewer: rerun+http://HOST:PORT/relay)" if stream else ""
    parser.add_argument(
        "--rerun", metavar="PATH.rrd" + ("|URL" if stream else ""),
        help=f"also record the run for the Rerun viewer into this .rrd file{where}; needs the [viewer] extra",
    )  # fmt: skip


def check_rerun(target, inputs, written=()):
    """Before any work: the Rerun SDK is there (else one line naming the extra) and a --rerun ``target``
    file obeys the output rule against the run's ``inputs`` and other outputs ``written`` ((flag, path)
    pairs); nothing without a target."""
    if target is None:
        return
    if not str(target).strip():
        raise InputError("--rerun '': expected a .rrd file name or a viewer URL")
    from .._files import check_outputs
    from ..evaluation.recording import is_url, require_rerun

    require_rerun()
    if not is_url(target):
        check_outputs(inputs, [*written, ("--rerun", target)])


#: The file name that sends ``--json`` to stdout.
STDOUT = "-"


def add_json_option(parser, what):
    """``--json [FILE]``: write ``what`` as JSON to FILE; ``-`` (or the bare flag) prints it on stdout in
    place of the tables."""
    parser.add_argument(
        "--json",
        nargs="?",
        const=STDOUT,
        metavar="FILE",
        help=f"write {what} as JSON to FILE ('-', or --json alone: print it on stdout in place of the tables)",
    )


def json_file(path):
    """The file ``--json`` writes, for the output rule (None for stdout or none)."""
    return None if path == STDOUT else path


def json_to_stdout(args):
    """Whether ``--json`` prints on stdout, so that the tables and notes stay off it."""
    return getattr(args, "json", None) == STDOUT


def emit_json(path, data):
    """Print ``data`` as JSON (``path`` ``-``) or write it to ``path`` and say so."""
    from .._files import json_text, write_json

    if path == STDOUT:
        sys.stdout.write(json_text(data))
    else:
        write_json(path, data)
        print(f"wrote {path}")
