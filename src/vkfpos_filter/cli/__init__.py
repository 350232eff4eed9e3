"""The ``vkfpos`` command: one sub-command a task, each in its own module.

Each verb module has ``add_parser(subparsers)`` and ``run(args) -> int``; heavy
imports happen inside ``run`` so that ``vkfpos --help`` stays fast.
"""

import argparse
import importlib
import os
import sys

from .. import __version__
from ..errors import VkfposError

#: The verbs, in the order `vkfpos --help` lists them (module names under vkfpos_filter.cli).
VERBS = ("demo", "filter", "calibrate", "eval", "plot", "compare", "synth", "run", "inspect", "annotate")


def build_parser():
    """The argument parser with every registered verb."""
    parser = argparse.ArgumentParser(
        prog="vkfpos",
        description="Camera localization from absolute and relative pose networks fused on SE(3).",
    )
    parser.add_argument("--version", action="version", version=f"vkfpos {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    subparsers = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb in VERBS:
        importlib.import_module(f".{verb}", __name__).add_parser(subparsers)
    return parser


def main(argv=None):
    """Entry point of the ``vkfpos`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    try:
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
        print(f"vkfpos {args.verb}: error: {error}", file=sys.stderr)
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
            f"vkfpos {args.verb}: internal error: {type(error).__name__}: {error} "
            "(run with --debug for the traceback, and please report it)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
