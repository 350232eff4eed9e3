"""Online localization: `Localizer.step` against the offline filter and smoother, an APR alone, gaps, and
`vkfpos run --camera` on a video file (flushed lines, Ctrl-C)."""

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _onnx_models as build
import cv2
import numpy as np
import pytest

from vkfpos_filter import InputError
from vkfpos_filter.data.predictions import Predictions
from vkfpos_filter.datasets.synthetic import Scene
from vkfpos_filter.fusion.sequences import filter_sequence, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.localization.localizer import Localizer
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.vision.odometry import geometric_rpr
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence


@pytest.fixture(scope="module")
def demo():
    return load_models(DEMO_MODELS), demo_sequence(100, 11, (128, 96))


def _steps(localizer, sequence, frames=None):
    frames = range(len(sequence)) if frames is None else frames
    return [localizer.step(sequence.read_image(i), sequence.timestamps[i]) for i in frames]


@pytest.mark.parametrize("noise", ["fixed", "adaptive"])
def test_step_by_step_equals_the_offline_filter(demo, noise):
    models, sequence = demo
    offline = filter_sequence(predict(sequence, models, batch=1, progress=False), noise=noise)  # refits at 40, 80
    estimates = _steps(Localizer(models, noise=noise), sequence)
    assert [e.index for e in estimates] == list(range(100))
    assert np.abs(np.stack([e.pose for e in estimates]) - offline.poses).max() <= 1e-9
    assert np.abs(np.stack([e.cov for e in estimates]) - offline.covs).max() <= 1e-9
    assert [e.accepted for e in estimates] == list(offline.accepted)
    from vkfpos_filter._kernels.ekf import ekf_step_into

    # the refits' factors are plain arrays: no second compiled step (seconds, at a live refit frame)
    arrays = [t for signature in ekf_step_into.signatures for t in signature if hasattr(t, "ndim")]
    assert arrays and all(t.mutable for t in arrays)


@pytest.mark.parametrize("policy", [{}, {"apr_scale": 0.01, "rpr_scale": 1e-3, "reinit_after": 2}])  # restarts
def test_fixed_lag_equals_the_smoother_over_the_frames_seen_so_far(demo, policy):
    models, sequence = demo
    localizer = Localizer(models, noise="fixed", lag=12, **policy)
    estimates = _steps(localizer, sequence, range(60))
    assert all(e.lagged is None for e in estimates[:12]) and localizer.window == 13  # a bounded window
    p = localizer.predictions()
    for k in range(12, 60) if policy else (12, 35, 59):
        seen = Predictions(p.timestamps[: k + 1], p.apr_pose[: k + 1], p.apr_log_var[: k + 1], p.rpr_pose[:k],
                           p.rpr_log_var[:k])  # fmt: skip
        smoothed = smooth_sequence(seen, noise="fixed", **policy)
        lagged = estimates[k].lagged
        assert lagged.index == k - 12 and lagged.timestamp == p.timestamps[k - 12]
        assert np.abs(lagged.pose - smoothed.poses[k - 12]).max() <= 1e-9
        assert np.abs(lagged.cov - smoothed.covs[k - 12]).max() <= 1e-9
    whole = localizer.finish()
    assert np.abs(whole.poses - smooth_sequence(p, noise="fixed", **policy).poses).max() == 0.0
    filtered = filter_sequence(p, noise="fixed", **policy)
    at_apr = np.abs(filtered.poses - se3.from_pose_vector(p.apr_pose)).max(axis=(1, 2)) < 1e-12
    assert np.sum(at_apr[1:] & ~filtered.accepted[1:]) >= (3 if policy else 0)  # restarts, where the chain breaks


@pytest.mark.parametrize("form, log_var", [("full", "block"), ("full", "axis"), ("shared", "none"), ("full", "none")])
def test_full_and_pose_only_model_sets_step_as_the_offline_filter(tmp_path, form, log_var):
    """Full APR and RPR models (the image into each), per-axis log-variances, and networks without any
    (the filter learns their noise): each step equals the offline filter over the same outputs."""
    from vkfpos_filter.datasets import open_dataset
    from vkfpos_filter.datasets.synthetic import write_dataset

    folder = (build.shared_set if form == "shared" else build.full_set)(tmp_path / "m", log_var=log_var)
    models = load_models(folder)
    data = write_dataset(tmp_path / "d", frames=12, sequences=1, seed=5, size=(32, 24), progress=False)
    sequence = open_dataset(data)[0]
    noise = "adaptive" if log_var == "none" else "fixed"
    localizer = Localizer(models, noise=noise)
    estimates = _steps(localizer, sequence)
    p = localizer.predictions()
    offline = predict(sequence, models, progress=False)
    assert np.allclose(p.apr_pose, offline.apr_pose) and np.allclose(p.rpr_pose, offline.rpr_pose)
    assert (p.apr_log_var is None) == (log_var == "none")
    expected = filter_sequence(p, noise=noise).poses
    assert np.abs(np.array([e.pose for e in estimates]) - expected).max() <= 1e-9


def test_skipped_frames_are_bridged_by_the_rpr_and_late_ones_refused(demo):
    models, sequence = demo
    kept = list(range(0, 100, 2)) + [99]
    localizer = Localizer(models, noise="fixed")
    estimates = _steps(localizer, sequence, kept)
    p = localizer.predictions()
    assert len(p) == len(kept) and p.rpr_pose.shape == (len(kept) - 1, 6)
    errors = [np.linalg.norm(e.pose[:3, 3] - sequence.poses[i][:3, 3]) for e, i in zip(estimates, kept, strict=True)]
    assert np.isfinite(errors).all() and np.median(errors) < 1.0
    with pytest.raises(InputError, match="after the previous frame"):
        localizer.step(sequence.read_image(0), sequence.timestamps[50])
    localizer.reset()
    assert len(localizer) == 0 and localizer.step(sequence.read_image(0), 0.0).index == 0


@pytest.mark.parametrize("noise", ["fixed", "adaptive"])
def test_an_apr_alone_runs_the_constant_velocity_prior_online(tmp_path, demo, noise):
    _, sequence = demo
    folder = tmp_path / "models"
    folder.mkdir()
    build.encoder(folder / "encoder.onnx")
    build.apr_head(folder / "apr_head.onnx")
    models = load_models(folder)
    offline = filter_sequence(predict(sequence, models, batch=1, progress=False), noise=noise)
    estimates = _steps(Localizer(models, noise=noise, lag=5), sequence)
    assert np.abs(np.stack([e.pose for e in estimates]) - offline.poses).max() <= 1e-9
    assert estimates[-1].lagged.index == 94
    if noise == "fixed":  # the lagged estimate is the smoother's over the frames so far, across restarts too
        policy = {"apr_scale": 1e-4, "acceleration": (1e-4, 1e-4), "reinit_after": 2}  # restarts at 3 of 60
        localizer = Localizer(models, noise="fixed", lag=5, **policy)
        estimates = _steps(localizer, sequence, range(60))
        p = localizer.predictions()
        for k in range(5, 60):
            seen = Predictions(p.timestamps[: k + 1], p.apr_pose[: k + 1], p.apr_log_var[: k + 1], None, None)
            smoothed = smooth_sequence(seen, noise="fixed", **policy)
            assert np.abs(estimates[k].lagged.pose - smoothed.poses[k - 5]).max() <= 1e-9


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A 1200-frame video of the demo room (100 frames played 12 times)."""
    path = tmp_path_factory.mktemp("video") / "room.avi"
    sequence = demo_sequence(100, 12, (128, 96))
    frames = [cv2.cvtColor(sequence.read_image(i), cv2.COLOR_RGB2BGR) for i in range(100)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
    for _ in range(12):
        for frame in frames:
            writer.write(frame)
    writer.release()
    return path


def test_camera_writes_one_flushed_line_per_frame_and_a_complete_file_on_ctrl_c(video, tmp_path):
    out = tmp_path / "live.tum"
    command = [sys.executable, "-m", "vkfpos_filter", "run", "--models", str(DEMO_MODELS), "--camera", str(video),
               "-o", str(out), "--noise", "fixed"]  # fmt: skip
    # a shell that starts the tests in the background ignores SIGINT, and Python then keeps ignoring it:
    # give the command line the disposition of a terminal's foreground job
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if out.is_file() and len(out.read_text().splitlines()) > 30:  # lines arrive while it runs
            break
        time.sleep(0.005)
    assert process.poll() is None, process.communicate()
    os.kill(process.pid, signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 0, stderr
    lines = out.read_text().splitlines()
    assert lines[0].startswith("#") and 30 <= len(lines) - 1 < 1200  # at least the lines seen before Ctrl-C
    assert all(len(line.split()) == 8 for line in lines[1:])  # complete lines only
    assert "stopped by Ctrl-C" in stdout and "latency per frame: median" in stdout


def test_a_camera_that_cannot_open_is_one_line(tmp_path, capfd):
    """OpenCV's own warnings (written to the stderr descriptor) are held back: the error says it all."""
    from vkfpos_filter.cli import main

    assert main(["run", "--models", str(DEMO_MODELS), "--camera", "97", "-o", str(tmp_path / "o.tum")]) == 1
    err = capfd.readouterr().err.strip()
    assert err.splitlines() == [err] and "--camera 97: OpenCV cannot open it" in err
    assert not (tmp_path / "o.tum").exists()


def test_camera_with_max_frames_and_lag(video, tmp_path, capsys):
    from vkfpos_filter.cli import main

    out = tmp_path / "lagged.tum"
    assert main(["run", "--models", str(DEMO_MODELS), "--camera", str(video), "-o", str(out), "--max-frames",
                 "50", "--lag", "8", "--noise", "fixed"]) == 0  # fmt: skip
    lines = out.read_text().splitlines()[1:]
    assert len(lines) == 50 and "--max-frames reached" in capsys.readouterr().out
    times = [float(line.split()[0]) for line in lines]
    assert times == sorted(times) and len(set(times)) == 50
    assert main(["run", "--models", str(DEMO_MODELS), "--camera", str(Path(video).with_name("none.avi")),
                 "-o", str(out)]) == 1  # fmt: skip
    assert "OpenCV cannot open it" in capsys.readouterr().err


def test_camera_with_the_geometric_rpr_is_monocular_and_needs_intrinsics(video, tmp_path, capsys):
    from vkfpos_filter.cli import main

    out = tmp_path / "mono.tum"
    K = Scene.opencv_intrinsics(128, 96)
    base = ["run", "--models", str(DEMO_MODELS), "--camera", str(video), "--rpr", "geometric", "-o", str(out)]
    intrinsics = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    assert main([*base, "--intrinsics", intrinsics, "--max-frames", "12", "--noise", "fixed"]) == 0
    assert len(out.read_text().splitlines()[1:]) == 12
    capsys.readouterr()
    for extra, words in (([], "needs the camera's --intrinsics"), (["--depth", str(tmp_path)], "no depth images")):
        assert main([*base, *extra, "-o", str(tmp_path / "x.tum")]) == 1
        err = capsys.readouterr().err.strip()
        assert err.splitlines() == [err] and words in err
    assert not (tmp_path / "x.tum").exists()


def test_recorded_frames_run_with_spinning_threads_and_live_ones_with_sleeping_ones(video, tmp_path, monkeypatch):
    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.networks import onnx_models

    spinning = []
    session = onnx_models.new_session

    def recording(path, provider=None, threads=None, spinning_threads=False):
        spinning.append(spinning_threads)
        return session(path, provider, threads, spinning_threads)

    monkeypatch.setattr(onnx_models, "new_session", recording)
    data = write_dataset(tmp_path / "data", frames=6, sequences=1, size=(128, 96), progress=False)
    assert main(["run", "--models", str(DEMO_MODELS), str(data), "-o", str(tmp_path / "files.tum"), "--quiet",
                 "--noise", "fixed"]) == 0  # fmt: skip
    assert spinning == [True] * 3  # encoder and two heads
    spinning.clear()
    assert main(["run", "--models", str(DEMO_MODELS), "--camera", str(video), "-o", str(tmp_path / "live.tum"),
                 "--max-frames", "3", "--noise", "fixed"]) == 0  # fmt: skip
    assert spinning == [False] * 3
    spinning.clear()
    load_models(DEMO_MODELS)
    assert spinning == [False] * 3  # the library's default: a live loop's


def test_a_warmed_up_localizer_steps_as_a_fresh_one_and_the_camera_says_when_it_compiles(
    demo, video, tmp_path, capsys, monkeypatch
):
    from vkfpos_filter.cli import main

    models, sequence = demo
    fresh = _steps(Localizer(models, noise="adaptive", lag=3), sequence, range(45))  # a refit at frame 40
    warmed = Localizer(models, noise="adaptive", lag=3)
    warmed.warm_up(sequence.read_image(50))
    assert len(warmed) == 0 and not warmed.needs_compiling()
    for a, b in zip(fresh, _steps(warmed, sequence, range(45)), strict=True):
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.cov, b.cov)
        assert (a.lagged is None) == (b.lagged is None)
        assert a.lagged is None or np.array_equal(a.lagged.pose, b.lagged.pose)
    for compiling in (True, False):
        monkeypatch.setattr(Localizer, "needs_compiling", lambda self, answer=compiling: answer)
        out = tmp_path / f"compiling-{compiling}.tum"
        assert main(["run", "--models", str(DEMO_MODELS), "--camera", str(video), "-o", str(out), "--max-frames", "5",
                     "--noise", "fixed"]) == 0  # fmt: skip
        assert ("compiling the live filter kernels once" in capsys.readouterr().err) == compiling
        lines = out.read_text().splitlines()[1:]
        assert len(lines) == 5 and float(lines[0].split()[0]) == 0.0  # a video's first frame is not lost to the warm-up


def test_a_background_refit_does_not_stop_the_step_and_is_taken_up_at_a_fixed_frame(demo, monkeypatch):
    import threading

    models, sequence = demo
    done = threading.Event()
    learn = Localizer.learn

    def changed(self, *args):  # the demo networks' noise is not identified: make the refit move the factors
        learned = learn(self, *args)
        return learned._replace(apr=tuple(3.0 * np.asarray(learned.apr)))

    def slow(self, *args):  # ... and end only when the test says so
        assert done.wait(60)
        return changed(self, *args)

    def run(background, at=None):
        localizer = Localizer(models, noise="adaptive", background_refits=background)
        poses, seconds = [], []
        for i in range(80):  # one refit, at frame 40, taken up at frame 45
            if i == at:
                done.set()  # the thread ends while frames go on arriving: when does not matter
            began = time.perf_counter()
            poses.append(localizer.step(sequence.read_image(i), sequence.timestamps[i]).pose)
            seconds.append(time.perf_counter() - began)
        return np.stack(poses), seconds, localizer.predictions()

    monkeypatch.setattr(Localizer, "learn", changed)
    in_step, _, p = run(False)
    monkeypatch.setattr(Localizer, "learn", slow)
    for at in (41, 44):
        done.clear()
        poses, seconds, _ = run(True, at=at)
        assert max(seconds[40:at]) < 5.0  # no step waited for the refit
        assert np.abs(poses - in_step).max() <= 1e-9  # every frame as with the refit in the step
    before = filter_sequence(p, noise="fixed")  # the factors before the refit
    assert np.abs(in_step[:45] - before.poses[:45]).max() <= 1e-9  # up to the take-up, the factors before
    assert np.abs(in_step[45:] - before.poses[45:]).max() > 1e-4  # from it on, what the refit learned


def test_an_adaptive_warm_up_compiles_the_refit_kernels_too(demo, monkeypatch):
    import vkfpos_filter._kernels as kernels
    from vkfpos_filter.fusion import backends

    models, sequence = demo
    monkeypatch.setattr(kernels, "cold", lambda given=None: given is None)  # only the filter and smoother passes
    assert Localizer(models, noise="adaptive").needs_compiling()
    assert not Localizer(models, noise="fixed").needs_compiling()
    used, compiled = [], backends.compiled_backend
    monkeypatch.setattr(backends, "compiled_backend", lambda: used.append(1) or compiled())
    cold_process = backends.ProcessBudget(10**9, True)  # a cold process's choice
    monkeypatch.setattr(backends, "PROCESS", cold_process)
    Localizer(models, noise="adaptive").warm_up(sequence.read_image(0))
    assert used  # the refit's EM ran compiled: a live run's first refit has nothing left to compile


@pytest.mark.parametrize("noise", ["fixed", "adaptive"])
def test_a_geometric_localizer_equals_the_offline_filter_across_missing_steps(noise):
    from vkfpos_filter.workflows.demo import demo_sequence

    sequence = demo_sequence(90, 12)
    localizer = Localizer(DEMO_MODELS, noise=noise, rpr="geometric", intrinsics=sequence.intrinsics)
    poses = []
    for k in range(len(sequence)):
        image, depth = sequence.read_image(k), sequence.read_depth(k)
        if k == 50:  # a blank view: geometry cannot answer for the steps into and out of it
            image = np.full_like(image, 127)
        poses.append(localizer.step(image, sequence.timestamps[k], depth).pose)
    p = localizer.predictions()
    assert list(np.flatnonzero(~p.rpr_valid)) == [49, 50]
    valid = p.rpr_valid  # the full covariances too, as `with_geometric_rpr` writes them
    np.testing.assert_allclose(np.log(np.diagonal(p.rpr_cov[valid], axis1=1, axis2=2)), p.rpr_log_var[valid])
    offline = filter_sequence(p, noise=noise)
    assert np.abs(np.stack(poses) - offline.poses).max() <= 1e-9


def test_a_geometric_localizer_needs_intrinsics_and_depth_of_the_image_size():
    from vkfpos_filter.vision.camera import Camera

    with pytest.raises(InputError, match="intrinsics"):
        Localizer(DEMO_MODELS, rpr="geometric")
    with pytest.raises(InputError, match="`intrinsics`: the camera matrix must be 3x3 numbers, got str"):
        Localizer(DEMO_MODELS, rpr="geometric", intrinsics="abc")
    with pytest.raises(InputError, match="`intrinsics`: the focal length must be positive"):
        Localizer(DEMO_MODELS, rpr="geometric", intrinsics=np.diag([-100.0, 100.0, 1.0]))
    with pytest.raises(InputError, match="distortion coefficients must be 4, 5, 8, 12 or 14"):
        Localizer(DEMO_MODELS, rpr="geometric", intrinsics=Camera(np.eye(3), np.ones(2)))
    with pytest.raises(InputError, match="'network', 'geometric' or 'none'"):
        Localizer(DEMO_MODELS, rpr="flow")
    localizer = Localizer(DEMO_MODELS, rpr="geometric", intrinsics=np.eye(3))
    with pytest.raises(InputError, match="depth"):
        localizer.step(np.zeros((96, 128, 3), np.uint8), 0.0, np.ones((96, 127)))
    assert len(localizer) == 0  # nothing was taken


def test_a_geometric_localizer_without_depth_is_monocular():
    """Steps without depth: the rotation from the images, the translation left to the motion prior; the
    same as the offline filter of the same predictions."""
    from vkfpos_filter.workflows.demo import demo_sequence

    sequence = demo_sequence(30, 13)
    localizer = Localizer(DEMO_MODELS, noise="fixed", rpr="geometric", intrinsics=sequence.intrinsics)
    poses = [localizer.step(sequence.read_image(k), sequence.timestamps[k]).pose for k in range(len(sequence))]
    p = localizer.predictions()
    assert p.rpr_valid.all() and np.all(p.rpr_pose[:, :3] == 0.0)
    true = se3.to_pose_vector(se3.inverse(sequence.poses[:-1]) @ sequence.poses[1:])
    assert np.sqrt(np.mean(np.sum((p.rpr_pose[:, 3:] - true[:, 3:]) ** 2, axis=1))) < np.radians(0.5)
    assert np.abs(np.stack(poses) - filter_sequence(p, noise="fixed").poses).max() <= 1e-9
    offline, _, _ = geometric_rpr(dataclasses.replace(sequence, _depth_reader=None), progress=False)
    np.testing.assert_array_equal(p.rpr_pose, offline)  # the bias measured over the same windows


def test_a_take_up_filters_one_frame_again_in_its_step(demo, monkeypatch):
    """The refit's thread filters frames 0 .. 39 again with what it learned, and each step after it ended
    takes that state through the frame before it: the take-up step (frame 45) filters one frame again,
    whatever the frames so far (before, it filtered all of them again)."""
    models, sequence = demo
    from vkfpos_filter.localization.online_filters import OnlineEKF

    spans, advance = [], OnlineEKF.advance_to

    def recorded(self, state, k, end, scales):
        spans.append((len(self.frames) - 1, end - k))
        return advance(self, state, k, end, scales)

    monkeypatch.setattr(OnlineEKF, "advance_to", recorded)
    localizer = Localizer(models, noise="adaptive")
    for i in range(50):
        if i == 41:
            localizer.wait_for_refit()  # the thread has ended before frame 41 arrives
        localizer.step(sequence.read_image(i), sequence.timestamps[i])
    assert spans == [(41, 1), (42, 1), (43, 1), (44, 1), (45, 1)]  # each step the frame before it, to the take-up


def _bad_frames(sequence):
    """(frame index, what goes wrong, the bad step's arguments): each kind of failure a step can meet."""
    image = sequence.read_image(20)
    return [
        ("float image", (image.astype(np.float64), sequence.timestamps[20])),
        ("NaN image", (np.full(image.shape, np.nan), sequence.timestamps[20])),
        ("no image", (None, sequence.timestamps[20])),
        ("late frame", (image, sequence.timestamps[5])),
        ("NaN time", (image, float("nan"))),
    ]


@pytest.mark.parametrize("rpr", ["network", "geometric"])
def test_a_failed_step_leaves_the_localizer_as_before_it(demo, rpr, monkeypatch):
    models, _ = demo
    sequence = demo_sequence(40, 12)
    kwargs = {"noise": "fixed", "rpr": rpr, "intrinsics": sequence.intrinsics if rpr == "geometric" else None}

    def frame(k):
        return (sequence.read_image(k), sequence.timestamps[k]) + ((sequence.read_depth(k),) if rpr == "geometric"
                                                                   else ())  # fmt: skip

    clean = Localizer(models, **kwargs)
    expected = [clean.step(*frame(k)).pose for k in range(40)]
    tested = Localizer(models, **kwargs)
    failures = _bad_frames(sequence)
    if rpr == "geometric":  # a frame of another size (the tracker would fail inside OpenCV); depth in millimetres
        failures.append(("another size", (np.zeros((48, 64, 3), np.uint8), sequence.timestamps[20])))
        failures.append(
            ("millimetres", (sequence.read_image(20), sequence.timestamps[20], 1000 * sequence.read_depth(20)))
        )
    poses = [tested.step(*frame(k)).pose for k in range(20)]
    for _what, arguments in failures:
        with pytest.raises(InputError):
            tested.step(*arguments)
    encoder = models.encoder
    monkeypatch.setattr(encoder, "run_checked", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("a network")))
    with pytest.raises(RuntimeError):  # a network raising inside the step, after the checks
        tested.step(*frame(20))
    monkeypatch.undo()
    poses += [tested.step(*frame(k)).pose for k in range(20, 40)]
    assert len(tested) == 40
    assert np.array_equal(np.stack(poses), np.stack(expected))  # as if the bad frames had never come


def test_grey_and_rgba_images_are_converted_and_float_ones_refused(demo):
    models, sequence = demo
    image = sequence.read_image(0)
    grey = image[:, :, 1].copy()
    rgb_of_grey, rgba = (
        np.repeat(grey[:, :, None], 3, axis=2),
        np.dstack([image, np.full(image.shape[:2], 255, np.uint8)]),
    )
    a, b = Localizer(models, noise="fixed"), Localizer(models, noise="fixed")
    assert np.array_equal(a.step(grey, 0.0).pose, b.step(rgb_of_grey, 0.0).pose)
    assert np.array_equal(a.step(rgba, 0.1).pose, b.step(image, 0.1).pose)
    with pytest.raises(InputError, match="`image` must be RGB uint8"):
        a.step(image / 255.0, 0.2)


def test_a_localizer_that_will_compile_says_so_once_at_its_first_frame(demo, monkeypatch, caplog):
    from vkfpos_filter.fusion import backends

    models, sequence = demo
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget())
    monkeypatch.setattr(backends, "ANNOUNCE", backends.log_compiling)
    monkeypatch.setattr(Localizer, "needs_compiling", lambda self: True)
    with caplog.at_level("WARNING", logger="vkfpos_filter"):
        for localizer in (Localizer(models, noise="fixed"), Localizer(models, noise="fixed")):
            _steps(localizer, sequence, range(3))
    said = [r.getMessage() for r in caplog.records if "compiling the filter kernels once" in r.getMessage()]
    assert len(said) == 1 and "cached in" in said[0]
