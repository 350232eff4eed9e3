"""What recording a run for Rerun costs: `vkfpos demo` with and without `--rerun`, in the same run.

Run: python benchmarks/recording.py [--repeat N]

Each repeat runs the whole `vkfpos demo` process (300 frames: rendering, the networks, both systems'
filters and smoothers, the files) once without and once with `--rerun DEMO.rrd`, alternately; reported:
the median wall time of each, their ratio, and the recording's size.
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def wall(command):
    began = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - began


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    demo = [sys.executable, "-m", "vkfpos_filter", "demo", "--quiet"]
    with tempfile.TemporaryDirectory() as scratch:
        out, rrd = Path(scratch) / "demo", Path(scratch) / "demo.rrd"
        wall(demo + ["--out", str(out)])  # kernels compiled or loaded, caches warm
        plain, recorded = [], []
        for _ in range(args.repeat):
            plain.append(wall(demo + ["--out", str(out)]))
            recorded.append(wall(demo + ["--out", str(out), "--rerun", str(rrd)]))
        size = rrd.stat().st_size
    plain.sort(), recorded.sort()
    a, b = plain[len(plain) // 2], recorded[len(recorded) // 2]
    print("| `vkfpos demo` (300 frames) | median wall time (s) |\n|---|---:|")
    print(f"| without --rerun | {a:.2f} |\n| with --rerun | {b:.2f} |")
    print(f"\nrecording adds {100 * (b / a - 1):.0f} % ({args.repeat} runs each, alternately); "
          f"the recording: {size / 2**20:.1f} MiB")  # fmt: skip


if __name__ == "__main__":
    main()
