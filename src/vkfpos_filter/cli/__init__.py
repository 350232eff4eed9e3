"""The ``vkfpos`` command: one sub-command a task, each in its own module.

Each verb module has ``add_parser(subparsers)`` and ``run(args) -> int``; heavy
imports happen inside ``run`` so that ``vkfpos --help`` stays fast.

May import: every wing (lazily, inside each verb's ``run``).
"""

import argparse
import contextlib
import importlib
import logging
import os
import re
import sys

from .. import __version__
from ..errors import VkfposError

#: The verbs, in the order `vkfpos --help` lists them (module names under vkfpos_filter.cli).
VERBS = (
    "demo",
    "filter",
    "calibrate",
    "eval",
    "plot",
    "view",
    "compare",
    "synth",
    "run",
    "odometry",
    "inspect",
    "annotate",
    "quantize",
)


#: One or two commands a verb, shown at the end of its --help.
EXAMPLES = {
    "demo": ("vkfpos demo", "vkfpos demo --out my-demo --frames 200 --rerun demo.rrd"),
    "filter": ("vkfpos filter predictions.npz -o ekf.tum", "vkfpos filter predictions.npz --smooth -o smoother.tum"),
    "calibrate": ("vkfpos calibrate vkfpos-demo/predictions.npz", "vkfpos calibrate a.npz b.npz --per-block --json"),
    "eval": (
        "vkfpos eval vkfpos-demo/ekf.tum vkfpos-demo/ground_truth.tum",
        "vkfpos eval ekf.tum --gt gt.tum --align se3 --json report.json",
    ),
    "plot": ("vkfpos plot vkfpos-demo/ekf.npz --gt vkfpos-demo/ground_truth.tum -o ekf.png",),
    "view": ("vkfpos view demo.rrd",),
    "compare": ("vkfpos compare vkfpos-demo/single_shot.tum vkfpos-demo/ekf.tum --gt vkfpos-demo/ground_truth.tum",),
    "synth": ("vkfpos synth room --scene demo", "vkfpos synth room2 --sequences 2 --frames 100 --size 320x240"),
    "run": ("vkfpos run room --models demo -o room.tum", "vkfpos run --camera 0 --models demo -o live.tum"),
    "odometry": ("vkfpos odometry room/seq-01 --apr predictions.npz -o geometric.npz",),
    "inspect": ("vkfpos inspect demo", "vkfpos inspect my_models/apr.onnx"),
    "annotate": ("vkfpos annotate posenet.onnx --role apr --rotation logq -o posenet_vkfpos.onnx",),
    "quantize": ("vkfpos quantize demo --calibration room -o demo_int8",),
}


class _HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with the examples section kept line by line."""

    def _fill_text(self, text, width, indent):
        if text.startswith("examples:"):
            return text
        return super()._fill_text(text, width, indent)


class _VerbParser(argparse.ArgumentParser):
    """A parser whose usage error is two lines: where to look, then what is wrong."""

    def error(self, message):
        self.exit(2, f"usage: {self.prog} ... (see {self.prog} --help)\n{self.prog}: error: {message}\n")


def build_parser():
    """The argument parser with every registered verb."""
    parser = _VerbParser(
        prog="vkfpos",
        description="Camera localization from absolute and relative pose networks fused on SE(3).",
    )
    parser.add_argument("--version", action="version", version=f"vkfpos {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="more messages on stderr (-v: what is read and matched; -vv: debug); also after the verb",
    )
    subparsers = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_VerbParser)
    for verb in VERBS:
        importlib.import_module(f".{verb}", __name__).add_parser(subparsers)
        verb_parser = subparsers.choices[verb]
        verb_parser.formatter_class = _HelpFormatter
        verb_parser.epilog = "examples:\n" + "\n".join(f"  {command}" for command in EXAMPLES[verb])
        verb_parser.add_argument(
            "-v", "--verbose", action="count", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )  # as `vkfpos -v VERB` (shown in `vkfpos --help`)
    return parser


def _verb_parsers(parser):
    """verb -> its sub-parser."""
    (subparsers,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return subparsers.choices


#: A comma-separated list of numbers that starts with a minus sign (argparse would take it for an option).
_NEGATIVE_LIST = re.compile(r"^-[0-9.]+(e[-+]?[0-9]+)?(,[-+]?[0-9.]*(e[-+]?[0-9]+)?)+$", re.IGNORECASE)


def _joined_negative_lists(argv):
    """``--option -1,2,3`` as ``--option=-1,2,3``, so that the list reaches the option's own check."""
    out = []
    for token in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE_LIST.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def main(argv=None):
    """Entry point of the ``vkfpos`` console script; returns the exit status."""
    parser = build_parser()
    argv = _joined_negative_lists(sys.argv[1:] if argv is None else list(argv))
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the verb's own usage, not the top-level one
        verb_parser = _verb_parsers(parser).get(args.verb, parser)
        verb_parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.verb is None:
        parser.print_help()
        return 0
    restore_logging = _log_to_stderr(args.verb, args.verbose)
    try:
        with _opencv_quiet(args.verbose < 2):
            status = args.run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return status
    except BrokenPipeError:  # the reader (head, less) closed the pipe: stop quietly, as the Unix tools do
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        except (OSError, ValueError, AttributeError):  # stdout is not a file descriptor
            pass
        return 141
    except KeyboardInterrupt:
        print(f"vkfpos {args.verb}: interrupted", file=sys.stderr)
        return 130
    except (VkfposError, OSError) as error:
        if args.debug:
            raise
        print(f"vkfpos {args.verb}: error: {_one_line(error)}", file=sys.stderr)
        return 1
    except MemoryError:
        if args.debug:
            raise
        print(f"vkfpos {args.verb}: error: out of memory; try a smaller input or batch", file=sys.stderr)
        return 1
    except Exception as error:  # a bug, not bad input: still one line, the traceback with --debug
        if args.debug:
            raise
        print(
            f"vkfpos {args.verb}: internal error: {type(error).__name__}: {_one_line(error)} "
            "(run with --debug for the traceback, and please report it)",
            file=sys.stderr,
        )
        return 2
    finally:
        restore_logging()


@contextlib.contextmanager
def _opencv_quiet(quiet):
    """OpenCV's own log kept back (shown with -vv): each error it would report is said in one line of ours.
    Before OpenCV loads, through its ``OPENCV_LOG_LEVEL`` (a level the user set is kept); once loaded, through
    its log level."""
    if not quiet:
        yield
        return
    if "cv2" in sys.modules:
        from .._opencv_log import errors_only

        with errors_only(silent=True):
            yield
        return
    given = os.environ.get("OPENCV_LOG_LEVEL")
    os.environ["OPENCV_LOG_LEVEL"] = given or "SILENT"
    try:
        yield
    finally:
        if given is None:
            os.environ.pop("OPENCV_LOG_LEVEL", None)


def _one_line(error):
    """The error's text on one line (onnxruntime's and numpy's messages may span several)."""
    return " ".join(str(error).split())


class _Formatter(logging.Formatter):
    def __init__(self, verb):
        super().__init__()
        self.verb = verb

    def format(self, record):
        return f"vkfpos {self.verb}: {record.levelname.lower()}: {record.getMessage()}"


def _log_to_stderr(verb, verbose):
    """The library's log records on stderr as ``vkfpos VERB: warning: ...``: warnings always, info with
    -v, debug with -vv. Returns the function that puts the logger back as it was."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(verb))
    logger = logging.getLogger("vkfpos_filter")
    level, propagate = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING if verbose == 0 else logging.INFO if verbose == 1 else logging.DEBUG)
    logger.propagate = False

    def restore():
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate

    return restore


if __name__ == "__main__":
    sys.exit(main())
