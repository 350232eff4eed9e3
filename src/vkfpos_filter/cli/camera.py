"""`vkfpos run --camera SOURCE`: localize a live camera (or a video, a stream) frame by frame."""

import threading
import time
from pathlib import Path

import numpy as np

from ..errors import InputError


class _Newest:
    """Reads a live source on a thread and keeps only its newest frame (the ones never taken are counted)."""

    def __init__(self, capture):
        self.capture, self.lock, self.frame, self.skipped, self.done = capture, threading.Lock(), None, 0, False
        self.fresh = threading.Condition(self.lock)
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        while True:
            ok, image = self.capture.read()
            stamp = time.monotonic()
            with self.lock:
                if not ok:
                    self.done = True
                    self.fresh.notify()
                    return
                if self.frame is not None:
                    self.skipped += 1
                self.frame = (image, stamp)
                self.fresh.notify()

    def take(self):
        """(BGR image, capture time) of the newest frame, waiting for one; None when the source has ended."""
        with self.lock:
            while self.frame is None and not self.done:
                self.fresh.wait()
            frame, self.frame = self.frame, None
            return frame


class _Sequential:
    """Every frame of a video file, in order, with the file's timestamps."""

    def __init__(self, capture):
        import cv2

        self.capture, self.skipped, self.cv2, self.count = capture, 0, cv2, 0
        self.fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.last = -np.inf

    def take(self):
        ok, image = self.capture.read()
        if not ok:
            return None
        stamp = self.capture.get(self.cv2.CAP_PROP_POS_MSEC) / 1000.0
        if not stamp > self.last:  # a container without usable times: frame number / fps
            stamp = max(self.last + 1e-6, self.count / self.fps)
        self.last, self.count = stamp, self.count + 1
        return image, stamp


def open_source(source, quiet=True):
    """A frame reader for a device index, a device path, a stream URL (newest frame) or a video file (every
    frame), and whether it is live. ``quiet``: OpenCV's and FFmpeg's own log lines while opening are held
    back (the error says what failed; ``-v`` shows them)."""
    import os

    import cv2

    from .._opencv_log import errors_only

    live = not Path(source).is_file()
    ffmpeg = os.environ.get("OPENCV_FFMPEG_LOGLEVEL")
    if quiet:
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's AV_LOG_QUIET, unless the user set one
    try:
        with errors_only(quiet, silent=True):  # a source that does not open is said in one line below
            capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    finally:
        if ffmpeg is None:
            os.environ.pop("OPENCV_FFMPEG_LOGLEVEL", None)
    if not capture.isOpened():
        raise InputError(f"--camera {source}: OpenCV cannot open it (a device index, a device path, a video or a URL)")
    return (_Newest(capture) if live else _Sequential(capture)), live


def live_camera(args):
    """The camera (a Camera: K and distortion) for ``--rpr geometric`` on a live source, from --intrinsics;
    None otherwise. A live source has no depth images, so its geometric RPR is monocular."""
    from ..vision.camera import read_calibration

    if args.depth is not None:
        raise InputError(f"--depth {args.depth}: a --camera source has no depth images (its geometric RPR is "
                         "monocular)")  # fmt: skip
    if args.rpr != "geometric":
        return None
    if args.intrinsics is None:
        raise InputError(f"--camera {args.camera}: --rpr geometric needs the camera's --intrinsics "
                         "(fx,fy,cx,cy or an OpenCV calibration file)")  # fmt: skip
    return read_calibration(args.intrinsics)


def run_camera(args, options):
    """Localize until the source ends, --max-frames, or Ctrl-C; one flushed TUM line per estimate."""
    from ..localization.localizer import Localizer
    from ..localization.online_arguments import check_lag
    from ..networks.onnx_models import load_models

    check_lag(args.lag)
    models = load_models(args.models, provider=args.provider)
    camera = live_camera(args)
    reader, live = open_source(args.camera, quiet=not args.verbose)
    # learning runs on a thread: no step waits for it
    localizer = Localizer(models, options, lag=args.lag, rpr=args.rpr, intrinsics=camera)
    recorder = None
    if args.rerun:
        from ..evaluation.recording import Recorder

        recorder = Recorder(args.rerun, application_id="vkfpos_camera")
    with open(args.output, "w") as out:
        out.write("# timestamp tx ty tz qx qy qz qw\n")
        out.flush()
        latencies, frames, interrupted = _localize_frames(localizer, reader, live, recorder, args, out)
        if args.lag and frames:  # the last frames, smoothed to the end
            tail = localizer.finish()
            for k in range(max(0, frames - args.lag), frames):
                out.write(_tum_line(tail.timestamps[k], tail.poses[k]))
            out.flush()
    if recorder is not None:
        recorder.close()
    ms = np.asarray(latencies) * 1e3
    how = (
        "stopped by Ctrl-C"
        if interrupted
        else "the source ended"
        if args.max_frames is None or frames < args.max_frames
        else "--max-frames reached"
    )
    print(f"{args.camera}: {frames} frames localized ({how}); wrote {args.output}")
    if reader.skipped:
        print(f"{reader.skipped} frames arrived while one was being localized and were skipped (the newest was taken)")
    if len(ms):
        print(f"latency per frame: median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms")
    return 0


def _tum_line(timestamp, pose):
    """One TUM line (timestamp tx ty tz qx qy qz qw) of a pose (4, 4)."""
    from ..lie import se3

    t, q = se3.to_quaternion(pose, order="xyzw")
    return f"{timestamp:.9f} " + " ".join(f"{v:.9f}" for v in (*t, *q)) + "\n"


def _localize_frames(localizer, reader, live, recorder, args, out):
    """Step the Localizer over the source's frames, writing a line an estimate: (latencies s, frames,
    whether Ctrl-C stopped it)."""
    import sys

    import cv2

    from ..fusion import backends

    latencies, frames, start = [], 0, None
    try:
        pending = reader.take()
        if pending is not None:  # compile or load the kernels before the first frame is timed
            if localizer.needs_compiling():
                print("compiling the live filter kernels once (15-40 s by the CPU; later runs load them)",
                      file=sys.stderr, flush=True)  # fmt: skip
                backends.PROCESS.announced = True
            localizer.warm_up(cv2.cvtColor(pending[0], cv2.COLOR_BGR2RGB))
            pending = None if live else pending  # a live source's first frame is stale by now
        localizer.recorder = recorder  # (the warm-up's frames are not recorded)
        while args.max_frames is None or frames < args.max_frames:
            frame, pending = pending or reader.take(), None
            if frame is None:
                break
            image, stamp = frame
            start = stamp if start is None else start
            began = time.perf_counter()
            estimate = localizer.step(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), stamp - start if live else stamp)
            written = estimate.lagged if args.lag else estimate
            if written is not None:
                out.write(_tum_line(written.timestamp, written.pose))
                out.flush()
            latencies.append(time.perf_counter() - began)  # networks, filter and the written line
            frames += 1
    except KeyboardInterrupt:
        return latencies, frames, True
    return latencies, frames, False
