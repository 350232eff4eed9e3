"""The output rule (vkfpos_filter._files.check_outputs) on every verb: no output onto what the run reads,
into a scanned input folder under an input's name, over a device or a pipe, or beside one; bounded work
refused before anything is written; options that make no sense refused in one line. Inputs stay
byte-identical and nothing is left behind."""

import os
import stat

import pytest
from _helpers import demo_room

from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import write_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.datasets.synthetic import Scene, write_dataset
from vkfpos_filter.workflows.demo import DEMO_MODELS


def _tree(folder):
    """Every file under ``folder`` with its bytes (and every folder, as None)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs:
            out[os.path.relpath(os.path.join(root, name), folder)] = None
        for name in files:
            path = os.path.join(root, name)
            out[os.path.relpath(path, folder)] = open(path, "rb").read() if os.path.isfile(path) else "special"
    return out


def _one_line(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and " error: " in err, err
    for word in words:
        assert word in err, err
    return err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("outputs")
    t, T = handheld_trajectory(40, seed=3)
    save_predictions(folder / "pred.npz", simulate_predictions(t, T, seed=4))
    write_trajectory(folder / "gt.tum", Trajectory(t, T))
    write_dataset(folder / "data", frames=3, sequences=2, size=(32, 24), progress=False)
    return folder


def test_a_device_is_written_in_place_never_replaced(files, capsys):
    before = os.stat("/dev/null")
    assert main(["filter", str(files / "pred.npz"), "-o", "/dev/null", "--noise", "fixed"]) == 0
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)
    assert not any(name.startswith(".null") for name in os.listdir("/dev"))  # no temporary beside it
    capsys.readouterr()


def test_a_named_pipe_is_written_in_place(files, tmp_path, capsys):
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    read = {}

    import threading

    def reader():
        with open(pipe, "rb") as stream:
            read["bytes"] = stream.read()

    thread = threading.Thread(target=reader)
    thread.start()
    assert main(["filter", str(files / "pred.npz"), "-o", str(pipe), "--noise", "fixed"]) == 0
    thread.join(30)
    assert stat.S_ISFIFO(os.stat(pipe).st_mode) and read["bytes"].count(b"\n") == 41  # the header, one TUM line a frame
    assert sorted(os.listdir(tmp_path)) == ["pipe"]
    capsys.readouterr()


def test_no_name_is_derived_beside_a_device(files, capsys):
    before = sorted(os.listdir("/dev"))
    assert main(["run", str(files / "data"), "--models", str(DEMO_MODELS), "-o", "/dev/null", "--quiet"]) == 1
    _one_line(capsys, "/dev/null", "device or a pipe")
    assert sorted(os.listdir("/dev")) == before


@pytest.mark.parametrize(
    "output",
    [
        "data/seq-01/frame-000000.color.png",
        "data/seq-01/frame-000001.pose.txt",
        "data/TrainSplit.txt",
        "data/seq-01/new.png",
    ],  # fmt: skip
)
def test_run_never_writes_into_the_dataset_it_reads(files, output, capsys):
    before = _tree(files)
    assert main(["run", str(files / "data"), "--models", str(DEMO_MODELS), "-o", str(files / output)]) == 1
    _one_line(capsys, "-o")
    assert _tree(files) == before


def test_run_never_writes_its_predictions_over_a_frame(files, capsys):
    before = _tree(files)
    frame = files / "data" / "seq-01" / "frame-000002.color.png"
    args = ["run", str(files / "data"), "--models", str(DEMO_MODELS), "-o", str(files / "out.tum")]
    assert main([*args, "--predictions", str(frame)]) == 1
    _one_line(capsys, "--predictions")
    assert _tree(files) == before


def test_run_never_writes_into_the_models_folder(files, tmp_path, capsys):
    models = tmp_path / "models"
    models.mkdir()
    for source in DEMO_MODELS.glob("*.onnx"):
        (models / source.name).write_bytes(source.read_bytes())
    before = _tree(models)
    assert main(["run", str(files / "data"), "--models", str(models), "-o", str(models / "encoder.onnx")]) == 1
    _one_line(capsys, "encoder", ".onnx", "--models")
    assert _tree(models) == before


def test_eval_never_replaces_the_ground_truth_it_read(files, tmp_path, capsys):
    data = tmp_path / "tum"
    data.mkdir()
    (data / "groundtruth.txt").write_bytes((files / "gt.tum").read_bytes())
    before = _tree(data)
    assert main(["eval", str(files / "gt.tum"), str(data), "--json", str(data / "groundtruth.txt")]) == 1
    _one_line(capsys, "--json")
    assert _tree(data) == before


def test_writing_beside_an_input_file_stays_fine(files, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "p.npz").write_bytes((files / "pred.npz").read_bytes())
    assert main(["filter", str(run / "p.npz"), "-o", str(run / "ekf.tum"), "--noise", "fixed"]) == 0
    assert (run / "ekf.tum").read_text().count("\n") == 41
    capsys.readouterr()


def test_synth_overwrite_removes_only_what_it_wrote(tmp_path, capsys):
    out = tmp_path / "synth"
    assert main(["synth", str(out), "--frames", "2", "--sequences", "2", "--size", "16x12"]) == 0
    (out / "seq-01" / "mine.txt").write_text("mine")
    capsys.readouterr()
    before = _tree(out)
    assert main(["synth", str(out), "--frames", "2", "--sequences", "1", "--size", "16x12", "--overwrite"]) == 1
    _one_line(capsys, "seq-01", "not touched")
    assert _tree(out) == before
    (out / "seq-01" / "mine.txt").unlink()
    (out / "seq-07").mkdir()
    (out / "seq-07" / "notes").mkdir()
    assert main(["synth", str(out), "--frames", "2", "--sequences", "1", "--size", "16x12", "--overwrite"]) == 1
    _one_line(capsys, "seq-07")
    assert (out / "seq-07" / "notes").is_dir()


@pytest.mark.parametrize("flags", [["--sequences", "100000000"], ["--frames", "1000000000000"]])
def test_synth_refuses_what_cannot_fit_before_writing(tmp_path, flags, capsys):
    out = tmp_path / "synth"
    assert main(["synth", str(out), *flags]) == 1
    _one_line(capsys, "GiB")
    assert not out.exists()


def test_a_live_lag_beyond_memory_is_refused(capsys):
    args = ["run", "--camera", "0", "--models", str(DEMO_MODELS), "-o", "/dev/null", "--lag", "100000000000000"]
    assert main(args) == 1
    _one_line(capsys, "lag", "GiB")


@pytest.mark.parametrize("frames", ["0", "-1"])
def test_max_frames_must_be_positive(frames, capsys):
    args = ["run", "--camera", "0", "--models", str(DEMO_MODELS), "-o", "/dev/null", "--max-frames", frames]
    assert main(args) == 1
    _one_line(capsys, "--max-frames")


def test_a_corrupt_frame_in_a_later_sequence_keeps_and_names_the_finished_ones(files, tmp_path, capsys):
    data = tmp_path / "data"
    scene, size = demo_room()
    write_dataset(data, frames=3, sequences=2, size=size, scene=scene, progress=False)  # what the models know
    (data / "seq-02" / "frame-000001.color.png").write_bytes(b"not a png")
    out = tmp_path / "out" / "est.tum"
    out.parent.mkdir()
    assert main(["run", str(data), "--models", str(DEMO_MODELS), "-o", str(out), "--quiet", "--noise", "fixed"]) == 1
    err = _one_line(capsys, "frame-000001.color.png", "finished and kept", "est_seq-01.tum")
    assert "WARN" not in err
    left = sorted(p.name for p in out.parent.iterdir())
    assert left == ["est_seq-01.tum", "est_seq-01_gt.tum"]  # the finished one, whole; nothing of the second


@pytest.mark.parametrize(
    "flags, words",
    [(["--rpe-delta", "0"], "--rpe-delta"), (["--rpe-delta", "-2"], "--rpe-delta"),
     (["--rpe-delta", "nan"], "--rpe-delta"), (["--rpe-delta", "1.5"], "whole number"),
     (["--n-align", "-5"], "--n-align"), (["--n-align", "0"], "--n-align")],
)  # fmt: skip
def test_eval_options_that_make_no_sense_are_refused(files, flags, words, capsys):
    assert main(["eval", str(files / "gt.tum"), str(files / "gt.tum"), *flags]) == 1
    _one_line(capsys, words)


def test_text_trajectories_beyond_any_map_are_refused(tmp_path, capsys):
    lines = "".join(f"{k} {1e300 if k == 2 else 0.1 * k} 0 0 0 0 0 1\n" for k in range(5))
    (tmp_path / "far.tum").write_text(lines)
    far = str(tmp_path / "far.tum")
    for verb in (["eval", far, far], ["plot", far, "--gt", far, "-o", str(tmp_path / "f.png")]):
        assert main(verb) == 1
        _one_line(capsys, "far.tum:3", "1e+08")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["far.tum"]


def test_a_text_file_named_npz_is_called_text(tmp_path, capsys):
    (tmp_path / "p.npz").write_text("timestamps apr_pose\n1 2 3\n")
    assert main(["filter", str(tmp_path / "p.npz"), "-o", str(tmp_path / "o.tum")]) == 1
    err = _one_line(capsys, "p.npz", "text")
    assert "pickle" not in err


def test_calibrate_on_one_frame_and_on_a_perfect_apr(tmp_path, capsys):
    t, T = handheld_trajectory(30, seed=5)
    p = simulate_predictions(t, T, seed=6)
    one = type(p)(p.timestamps[:1], p.apr_pose[:1], p.apr_log_var[:1], p.rpr_pose[:0], p.rpr_log_var[:0],
                  gt_pose=p.gt_pose[:1])  # fmt: skip
    save_predictions(tmp_path / "one.npz", one)
    assert main(["calibrate", str(tmp_path / "one.npz")]) == 1
    assert "nan" not in _one_line(capsys, "one.npz", "at least 2")
    perfect = type(p)(p.timestamps, p.gt_pose, p.apr_log_var, p.rpr_pose, p.rpr_log_var, gt_pose=p.gt_pose)
    save_predictions(tmp_path / "perfect.npz", perfect)
    assert main(["calibrate", str(tmp_path / "perfect.npz")]) == 1
    err = _one_line(capsys, "perfect.npz", "APR")
    assert "`scale`" not in err


def test_quantize_with_no_frames_names_the_option(files, tmp_path, capsys):
    args = ["quantize", str(DEMO_MODELS), "-o", str(tmp_path / "q"), "--calibration", str(files / "data")]
    assert main([*args, "--frames", "0"]) == 1
    _one_line(capsys, "frames", "8")
    assert main([*args[:2], "-o", str(DEMO_MODELS / "int8"), *args[4:]]) == 1
    _one_line(capsys, "models folder")
    assert not (tmp_path / "q").exists() and not (DEMO_MODELS / "int8").exists()


def test_check_outputs_in_python(tmp_path):
    from vkfpos_filter._files import check_outputs, derived_path
    from vkfpos_filter.errors import InputError

    (tmp_path / "a.txt").write_text("a")
    with pytest.raises(InputError, match="would overwrite the input"):
        check_outputs([("IN", tmp_path / "a.txt")], [("-o", tmp_path / "." / "a.txt")])
    with pytest.raises(InputError, match="would overwrite the output"):
        check_outputs([], [("-o", tmp_path / "b.tum"), ("--json", tmp_path / "b.tum")])
    with pytest.raises(InputError, match="does not exist"):
        check_outputs([], [("-o", tmp_path / "missing" / "b.tum")])
    check_outputs([("IN", tmp_path)], [("-o", tmp_path / "ekf.tum")])  # not a name a reader takes
    assert derived_path(tmp_path / "o.tum", "gt") == tmp_path / "o_gt.tum"


def test_an_outputs_format_follows_its_extension_or_the_name_is_refused(files, tmp_path, capsys):
    import numpy as np

    from vkfpos_filter.data.trajectory_io import read_trajectory

    data = write_dataset(tmp_path / "room", frames=6, sequences=1, size=(128, 96), scene=Scene.demo(), progress=False)
    base = ["run", str(data), "--models", "demo", "--quiet", "--noise", "fixed"]
    assert main([*base, "-o", str(tmp_path / "est.npz")]) == 0  # poses and covariances, not TUM text
    with np.load(tmp_path / "est.npz") as written:
        assert written["pose"].shape == (6, 4, 4) and written["cov"].shape == (6, 6, 6)
    assert main([*base, "-o", str(tmp_path / "est.kitti")]) == 0
    assert len((tmp_path / "est.kitti").read_text().split("\n")[0].split()) == 12
    assert np.allclose(
        read_trajectory(tmp_path / "est.kitti", "kitti").poses, read_trajectory(tmp_path / "est.npz").poses
    )
    capsys.readouterr()
    for argv, words in (
        ([*base, "-o", str(tmp_path / "est.foo")], ("est.foo (-o)", ".npz")),
        ([*base, "-o", str(tmp_path / "a.tum"), "--predictions", str(tmp_path / "p.tum")], ("p.tum (--predictions)",)),
        (["filter", str(files / "pred.npz"), "-o", str(tmp_path / "b.foo")], ("b.foo (-o)",)),
        (["filter", str(files / "pred.npz"), "-o", str(tmp_path / "c.tum"), "--save-npz", str(tmp_path / "c.tum2")],
         ("c.tum2 (--save-npz)",)),
        (["odometry", str(data / "seq-01"), "--apr", str(files / "pred.npz"), "-o", str(tmp_path / "j.tum")],
         ("j.tum (-o)", ".npz")),
        (["run", "--camera", str(tmp_path / "none.avi"), "--models", "demo", "-o", str(tmp_path / "live.npz")],
         ("live.npz (-o)", "TUM")),
    ):  # fmt: skip
        assert main(argv) == 1
        _one_line(capsys, *words)
    assert not [
        p.name for p in tmp_path.iterdir() if p.suffix in (".foo", ".tum2") or p.name.startswith(("j.", "live"))
    ]
    assert main(["filter", str(files / "pred.npz"), "-o", str(tmp_path / "f.npz"), "--noise", "fixed"]) == 0
    with np.load(tmp_path / "f.npz") as written:
        assert written["cov"].shape == (40, 6, 6)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (a device whose writes fail with ENOSPC)")
def test_outputs_are_written_as_a_set_when_the_disk_is_full(files, tmp_path, capsys):
    """A command's outputs are all written or none: with one of them on a full disk (/dev/full) the other is
    never made, and the one line names the path that failed."""
    cases = [
        ["filter", str(files / "pred.npz"), "-o", "/dev/full", "--save-npz", str(tmp_path / "b.npz")],
        ["filter", str(files / "pred.npz"), "-o", str(tmp_path / "a.tum"), "--save-npz", "/dev/full"],
        ["run", str(files / "data" / "seq-01"), "--models", str(DEMO_MODELS), "-o", str(tmp_path / "a.tum"),
         "--predictions", "/dev/full", "--quiet"],
    ]  # fmt: skip
    for argv in cases:
        assert main([*argv, "--noise", "fixed"]) == 1, argv
        text = capsys.readouterr().err
        errors = [line for line in text.splitlines() if " error: " in line]
        assert len(errors) == 1 and "No space left on device" in errors[0] and "/dev/full" in errors[0], text
        assert sorted(os.listdir(tmp_path)) == [], argv  # no output, no temporary


def test_synth_removes_what_it_wrote_when_the_disk_fills(tmp_path, monkeypatch):
    """A write that fails half-way through (the disk full at the 10th image, in the second sequence) leaves
    the finished sequence, readable, and nothing partial; failing in the first leaves the folder as it was."""
    import cv2

    from vkfpos_filter.datasets import synthetic

    calls, write = [], cv2.imwrite

    def full_after_nine(path, image):
        calls.append(path)
        return len(calls) < 10 and write(path, image)

    monkeypatch.setattr(synthetic.cv2, "imwrite", full_after_nine)
    with pytest.raises(OSError, match="is the disk full") as raised:
        write_dataset(tmp_path / "d", frames=4, sequences=2, size=(32, 24), progress=False)
    assert raised.value.filename == calls[-1] and len(calls) == 10  # in the second sequence
    assert sorted(os.listdir(tmp_path / "d")) == ["scene.json", "seq-01"]
    calls.clear()
    with pytest.raises(OSError, match="is the disk full"):
        write_dataset(tmp_path / "e", frames=8, sequences=2, size=(32, 24), progress=False)
    assert os.listdir(tmp_path / "e") == []
