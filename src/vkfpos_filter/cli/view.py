"""`vkfpos view`: open a Rerun recording in the Rerun viewer."""

from ..errors import InputError

#: The first bytes of an .rrd file.
RRD_MAGIC = b"RRF2"


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "view",
        help="open a Rerun recording (.rrd, from --rerun) in the Rerun viewer",
        description="Open a recording that `run`, `filter`, `demo` or `plot` wrote with --rerun in the Rerun "
        "viewer (the `rerun` command of the [viewer] extra), with its analytics asked off "
        "(RERUN_ANALYTICS_ENABLED=false). The recording is read, nothing is written; without a display, one line "
        "says so and nothing starts.",
    )
    parser.add_argument("recording", metavar="PATH.rrd", help="the recording to open")
    parser.set_defaults(run=run)


def run(args):
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from ..evaluation.recording import VIEWER_EXTRA, require_rerun

    path = Path(args.recording)
    if path.is_dir():
        raise InputError(f"{path}: a folder, not a recording (an .rrd file)")
    if path.exists() and not path.is_file():
        raise InputError(f"{path}: a device or a pipe, not a recording (an .rrd file); save the stream to a file")
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    with open(path, "rb") as file:
        if file.read(len(RRD_MAGIC)) != RRD_MAGIC:
            raise InputError(f"{path}: not a Rerun recording (an .rrd file starts with {RRD_MAGIC!r})")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError(f"{path}: no display here (DISPLAY and WAYLAND_DISPLAY are unset) for the viewer; open "
                         f"the recording where there is one (`rerun {path.name}`)")  # fmt: skip
    require_rerun("viewing a recording")
    viewer = shutil.which("rerun")
    if viewer is None:
        raise InputError(f"no Rerun viewer (the `rerun` command) on PATH: {VIEWER_EXTRA} installs one")
    return subprocess.call([viewer, str(path)], env=os.environ | {"RERUN_ANALYTICS_ENABLED": "false"})
