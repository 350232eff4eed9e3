"""The live loop a robot would run: frames from OpenCV, one Localizer step each, a pose (and a smoothed
pose 15 frames back) per frame.

With no SOURCE it renders a short video of the demo room and plays it as the camera; give a device index
(0), a device path or a stream URL to run it live (Ctrl-C stops it).
Run: python examples/live_camera.py [OUT_DIR] [SOURCE]
"""

import sys
import time
from pathlib import Path

import cv2
import numpy as np

from vkfpos_filter import Localizer, load_models
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence, demo_view


def demo_video(path, frames=150):
    size, textures = demo_view()  # the demo room as the shipped models know it
    sequence = demo_sequence(frames, seed=77, size=size, textures=textures)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, size)
    for i in range(len(sequence)):
        writer.write(cv2.cvtColor(sequence.read_image(i), cv2.COLOR_RGB2BGR))
    writer.release()
    return str(path)


def main(out_dir="vkfpos-example-live", source=None):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    source = source if source is not None else demo_video(out / "room.avi")
    camera = cv2.VideoCapture(int(source) if source.isdigit() else source)
    localizer = Localizer(load_models(DEMO_MODELS), lag=15)  # learning runs on a thread: no frame waits for it
    ok, first = camera.read()
    if ok:
        localizer.warm_up(cv2.cvtColor(first, cv2.COLOR_BGR2RGB))  # compile or load the kernels now
    start = time.monotonic()
    try:
        while True:
            ok, frame = camera.read()
            if not ok:
                break
            estimate = localizer.step(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), time.monotonic() - start)
            x, y, z = estimate.pose[:3, 3]
            sigma = np.sqrt(np.trace(estimate.cov[:3, :3]))
            if estimate.index % 30 == 0:
                print(f"frame {estimate.index}: ({x:.2f}, {y:.2f}, {z:.2f}) m +- {sigma:.2f} m", flush=True)
            if estimate.lagged is not None and estimate.index % 30 == 0:
                print(f"  smoothed frame {estimate.lagged.index}: {estimate.lagged.pose[:3, 3].round(2)} m")
    except KeyboardInterrupt:
        pass
    trajectory = localizer.finish()  # everything seen, smoothed to the end
    print(f"{len(trajectory)} frames; smoothed trajectory {trajectory}")


if __name__ == "__main__":
    main(*sys.argv[1:])
