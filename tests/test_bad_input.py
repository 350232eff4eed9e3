"""Bad input, case by case: one clear line naming the file (key, line, frame, model), inputs left as they
were, no output or temporary file left behind, and never a NaN or an indefinite covariance out of
legal input. The property-based counterpart is tests/test_fuzzing.py."""

import dataclasses
import itertools
import os

import _onnx_models as build
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from vkfpos_filter import FileFormatError, InputError, ModelError
from vkfpos_filter._files import TEMPORARY_TAG
from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import LOG_VAR_RANGE, Predictions, save_predictions
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import read_trajectory, write_trajectory
from vkfpos_filter.datasets import open_dataset, synthetic
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.datasets.synthetic import Augmentation, write_dataset
from vkfpos_filter.filtering import smoother
from vkfpos_filter.fusion import inputs, passes
from vkfpos_filter.fusion.sequences import filter_sequence, smooth_sequence
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_model, load_models


@pytest.fixture(scope="module")
def sequence():
    t, T = handheld_trajectory(120, seed=11)
    return simulate_predictions(t, T, seed=12), t, T


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def _one_line_error(capsys, *names):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err, err
    assert " error: " in err
    for name in names:
        assert str(name) in err, err
    return err


def _corrupt_predictions(folder, sequence):
    p, t, T = sequence
    save_predictions(folder / "good.npz", p)
    arrays = dict(np.load(folder / "good.npz"))
    raw = (folder / "good.npz").read_bytes()
    (folder / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0xFF
    (folder / "flipped.npz").write_bytes(bytes(flipped))
    np.savez(folder / "object.npz", **{**arrays, "apr_pose": arrays["apr_pose"].astype(object)})
    np.savez(folder / "text_times.npz", **{**arrays, "timestamps": arrays["timestamps"].astype(str)})
    np.savez(folder / "complex_times.npz", **{**arrays, "timestamps": arrays["timestamps"].astype(complex)})
    return ["truncated", "flipped", "object", "text_times", "complex_times"]


def test_corrupt_predictions_files_give_one_line_and_leave_no_output(tmp_path, sequence, capsys):
    for name in _corrupt_predictions(tmp_path, sequence):
        before = _snapshot(tmp_path)
        assert main(["filter", str(tmp_path / f"{name}.npz"), "-o", str(tmp_path / "out.tum")]) == 1
        _one_line_error(capsys, f"{name}.npz")
        assert _snapshot(tmp_path) == before  # nothing written, nothing changed, no temporary file


def test_non_real_timestamps_are_refused_not_coerced(sequence):
    p, _, _ = sequence
    for value in (p.timestamps.astype(str), p.timestamps.astype(complex)):
        with pytest.raises(FileFormatError, match="`timestamps` must hold real numbers"):
            dataclasses.replace(p, timestamps=value)


def test_trajectory_npz_with_zero_covariances_is_named(tmp_path, sequence, capsys):
    _, t, T = sequence
    np.savez(tmp_path / "est.npz", timestamps=t, pose=T, cov=np.zeros((len(t), 6, 6)))
    write_trajectory(tmp_path / "gt.tum", Trajectory(t, T))
    assert main(["eval", str(tmp_path / "est.npz"), str(tmp_path / "gt.tum")]) == 1
    assert "positive definite" in _one_line_error(capsys, "est.npz", "`cov` frame 0")


def test_a_byte_order_mark_is_read_as_text(tmp_path, sequence):
    _, t, T = sequence
    write_trajectory(tmp_path / "plain.tum", Trajectory(t, T))
    text = (tmp_path / "plain.tum").read_text()
    (tmp_path / "bom.txt").write_text(text, encoding="utf-8-sig")
    assert (tmp_path / "bom.txt").read_bytes().startswith(b"\xef\xbb\xbf")
    a, b = read_trajectory(tmp_path / "plain.tum"), read_trajectory(tmp_path / "bom.txt")
    assert np.array_equal(a.timestamps, b.timestamps) and np.array_equal(a.poses, b.poses)
    (tmp_path / "latin.txt").write_bytes("1.0 0 0 0 0 0 0 1 \xe9\n".encode("latin-1"))
    with pytest.raises(FileFormatError, match="latin.txt: not a UTF-8 text file"):
        read_trajectory(tmp_path / "latin.txt", "tum")


def _tum_rgbd(root, image_name):
    root.mkdir()
    (root / "rgb").mkdir()
    import cv2

    cv2.imwrite(str(root / "rgb" / "1.0.png"), np.zeros((4, 4, 3), np.uint8))
    (root / "rgb.txt").write_text(f"# timestamp filename\n1.0 rgb/1.0.png\n2.0 {image_name}\n", encoding="utf-8-sig")


@pytest.mark.parametrize("name", ["/etc/passwd", "../../outside.png", "rgb/../../outside.png"])
def test_listed_paths_that_leave_the_dataset_are_refused(tmp_path, name):
    _tum_rgbd(tmp_path / "tum", name)
    with pytest.raises(FileFormatError, match=r"rgb.txt:3: .* leaves the dataset folder"):
        open_dataset(tmp_path / "tum")
    cambridge = tmp_path / "cambridge"
    cambridge.mkdir()
    (cambridge / "dataset_train.txt").write_text(f"Camera\nImageFile, X Y Z W P Q R\n\n{name} 1 2 3 1 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"dataset_train.txt:4: .* leaves the dataset folder"):
        open_dataset(cambridge)


def test_a_tum_rgb_list_with_a_byte_order_mark_is_read(tmp_path):
    _tum_rgbd(tmp_path / "tum", "rgb/2.0.png")
    (sequence,) = open_dataset(tmp_path / "tum")
    assert list(sequence.timestamps) == [1.0, 2.0]


def test_cambridge_nan_names_the_line(tmp_path):
    (tmp_path / "dataset_train.txt").write_text("Camera\nImageFile, X Y Z W P Q R\n\nseq1/frame1.png 1 nan 3 1 0 0 0\n")
    with pytest.raises(FileFormatError, match=r"dataset_train.txt:4: NaN or inf"):
        open_dataset(tmp_path)


def test_plot_refuses_a_non_figure_name_and_a_folder(tmp_path, sequence, capsys):
    _, t, T = sequence
    write_trajectory(tmp_path / "gt.tum", Trajectory(t, T))
    (tmp_path / "out").mkdir()
    for target in ("fig.tum", "out/", "out"):
        before = _snapshot(tmp_path)
        assert main(["plot", str(tmp_path / "gt.tum"), str(tmp_path / "gt.tum"), "-o", str(tmp_path / target)]) == 1
        _one_line_error(capsys, target.rstrip("/"))
        assert _snapshot(tmp_path) == before and not list((tmp_path / "out").iterdir())
    assert main(["plot", str(tmp_path / "gt.tum"), str(tmp_path / "gt.tum"), "-o", str(tmp_path / "out/f.svg")]) == 0
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["f.svg"]


def test_stale_temporary_files_are_removed_on_the_next_write(tmp_path, sequence):
    _, t, T = sequence
    target = tmp_path / "est.tum"
    dead = tmp_path / f".est.tum{TEMPORARY_TAG}999999999-abcd.tmp"  # no such process
    live = tmp_path / f".est.tum{TEMPORARY_TAG}{os.getpid()}-abcd.tmp"  # a write in progress
    other = tmp_path / f".other.tum{TEMPORARY_TAG}999999999-abcd.tmp"  # another target's
    for path in (dead, live, other):
        path.write_text("partial")
    write_trajectory(target, Trajectory(t, T))
    assert not dead.exists() and live.exists() and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target.name, live.name, other.name])


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--lighting", "nan"], "lighting must be in"),
        (["--lighting", "1.5"], "lighting must be in"),
        (["--noise", "-1"], "noise must be a standard deviation"),
        (["--motion-blur", "-2"], "motion_blur must be an integer"),
        (["--size", "100000x100000"], "image size must be"),
        (["--size", "0x10"], "image size must be"),
        (["--frames", "0"], "at least one frame"),
    ],
)
def test_synth_refuses_bad_options_before_writing(tmp_path, capsys, flags, message):
    assert main(["synth", str(tmp_path / "out"), "--frames", "2", "--sequences", "1", *flags]) == 1  # last wins
    assert message in _one_line_error(capsys)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_synth_refuses_a_non_empty_folder_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["synth", str(out), "--frames", "2", "--sequences", "2", "--size", "16x12"]) == 0
    first = sorted(p.name for p in out.iterdir())
    capsys.readouterr()
    assert main(["synth", str(out), "--frames", "3", "--sequences", "2", "--size", "16x12"]) == 1
    assert "not empty" in _one_line_error(capsys, "out")
    assert main(["synth", str(out), "--frames", "3", "--sequences", "1", "--size", "16x12", "--overwrite"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == sorted(set(first) - {"seq-02"})
    assert len(open_dataset(out)[0]) == 3  # the new frames only, none of the old ones
    (out / "notes.txt").write_text("mine")
    assert main(["synth", str(out), "--frames", "2", "--sequences", "1", "--size", "16x12", "--overwrite"]) == 1
    assert "notes.txt" in _one_line_error(capsys) and (out / "notes.txt").read_text() == "mine"


def test_a_killed_synth_run_leaves_no_dataset_that_looks_complete(tmp_path, monkeypatch):
    real = synthetic.render_sequence

    def dies_in_the_second_sequence(scene, poses, *args, **kwargs):
        for k, image in enumerate(real(scene, poses, *args, **kwargs)):
            if dies_in_the_second_sequence.calls and k == 1:
                raise KeyboardInterrupt
            yield image
        dies_in_the_second_sequence.calls += 1

    dies_in_the_second_sequence.calls = 0
    monkeypatch.setattr(synthetic, "render_sequence", dies_in_the_second_sequence)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(tmp_path / "d", frames=3, sequences=2, size=(16, 12), progress=False)
    names = {p.name for p in (tmp_path / "d").iterdir()}
    assert "seq-01" in names and "seq-02" not in names and "TrainSplit.txt" not in names
    assert [s.name.split("/")[-1] for s in open_dataset(tmp_path / "d")] == ["seq-01"]  # not the partial one


@pytest.mark.parametrize("resize", ["shorter_side=0", "shorter_side=-5", "shorter_side=100000", "exact=60000x80000"])
def test_model_sizes_must_be_positive_and_bounded(tmp_path, resize):
    path = build.encoder(tmp_path / "encoder.onnx", {"vkfpos.resize": resize})
    with pytest.raises(ModelError, match="must be in \\[1, 8192\\]"):
        load_model(path)


def _static_encoder(path, shape, metadata):
    """The test encoder with a static input shape (N, 3, H, W) (ints fixed, strings free)."""
    model = onnx.load(str(build.encoder(path, metadata)))
    dims = model.graph.input[0].type.tensor_type.shape.dim
    for dim, value in zip(dims, shape, strict=True):
        if isinstance(value, int):
            dim.dim_value = value
        else:
            dim.dim_param = value
    onnx.save(model, str(path))
    return path


def test_a_static_image_size_must_match_the_preprocessing(tmp_path):
    with pytest.raises(ModelError, match="static 24x32 but resize shorter_side=24 without a crop"):
        _static_encoder(tmp_path / "e.onnx", ["N", 3, 24, 32], {"vkfpos.resize": "shorter_side=24"})
        load_model(tmp_path / "e.onnx")
    _static_encoder(tmp_path / "e.onnx", ["N", 3, 12, 14], {})  # exact=12x16
    with pytest.raises(ModelError, match="static 12x14 but the preprocessing gives 12x16"):
        load_model(tmp_path / "e.onnx")
    _static_encoder(
        tmp_path / "e.onnx", ["N", 3, 24, 24], {"vkfpos.resize": "shorter_side=24", "vkfpos.crop": "center=24x24"}
    )
    assert load_model(tmp_path / "e.onnx").spec.input_size == (24, 24)


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("frames")
    write_dataset(root, frames=7, sequences=1, seed=5, size=(32, 24), progress=False)
    return open_dataset(root)[0]


def test_a_static_batch_of_one_runs_frame_by_frame(tmp_path, frames):
    dynamic = build.shared_set(tmp_path / "dynamic")
    static = build.shared_set(tmp_path / "static")
    _static_encoder(static / "encoder.onnx", [1, 3, "H", "W"], {})
    assert load_model(static / "encoder.onnx").static_batch == 1
    a = predict(frames, load_models(dynamic), batch=4, progress=False)
    b = predict(frames, load_models(static), batch=4, progress=False)
    assert np.array_equal(a.apr_pose, b.apr_pose) and np.array_equal(a.rpr_pose, b.rpr_pose)


def test_outputs_that_keep_batch_one_are_refused(tmp_path, frames):
    folder = build.shared_set(tmp_path / "models")
    model = onnx.load(str(folder / "apr_head.onnx"))
    pose = next(n for n in model.graph.node if n.output[0] == "pose")
    pose.output[0] = "pose_rows"
    model.graph.node.append(helper.make_node("ReduceMean", ["pose_rows"], ["pose"], axes=[0], keepdims=1))
    model.graph.output[0].CopyFrom(helper.make_tensor_value_info("pose", TensorProto.FLOAT, [1, 6]))
    onnx.save(model, str(folder / "apr_head.onnx"))
    with pytest.raises(ModelError, match=r"apr_head.onnx: output 'pose' has shape \(1, 6\) for 4 inputs"):
        predict(frames, load_models(folder), batch=4, progress=False)


def test_non_finite_network_outputs_name_the_model_and_row(tmp_path, frames):
    folder = build.shared_set(tmp_path / "models")
    model = onnx.load(str(folder / "apr_head.onnx"))
    for init in model.graph.initializer:
        if init.name == "c":
            init.CopyFrom(onnx.numpy_helper.from_array(np.array([np.nan, -6.0], np.float32), "c"))
    onnx.save(model, str(folder / "apr_head.onnx"))
    with pytest.raises(ModelError, match=r"apr_head.onnx: output 'log_var' is NaN or inf on input row 0"):
        predict(frames, load_models(folder), batch=4, progress=False)


def test_an_inference_failure_names_the_model(tmp_path, frames, capsys):
    folder = build.shared_set(tmp_path / "models")
    _static_encoder(folder / "encoder.onnx", ["N", 3, 12, 16], {})
    model = load_models(folder)
    with pytest.raises(ModelError, match=r"encoder.onnx: inference failed on image \(2, 3, 5, 5\)") as raised:
        model.encode(np.zeros((2, 3, 5, 5), np.float32))
    assert "\n" in str(raised.value)  # onnxruntime's text spans lines: the command line prints it on one


@pytest.mark.parametrize(
    "error, status, printed",
    [(ModelError("m.onnx: inference failed (Got invalid dimensions\n index: 2 Got: 5\n)"), 1,
      "vkfpos synth: error: m.onnx: inference failed (Got invalid dimensions index: 2 Got: 5 )"),
     (RuntimeError("something\nbroke"), 2, "vkfpos synth: internal error: RuntimeError: something broke (run with")],
)  # fmt: skip
def test_an_error_is_one_line_and_debug_keeps_the_traceback(tmp_path, capsys, monkeypatch, error, status, printed):
    """Bad input (the library's errors) and bugs alike; onnxruntime's texts span lines."""
    from vkfpos_filter.cli import synth

    def failing(args):
        raise error

    monkeypatch.setattr(synth, "run", failing)
    assert main(["synth", str(tmp_path / "x")]) == status
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and err.startswith(printed)
    with pytest.raises(type(error), match="something|inference failed"):
        main(["--debug", "synth", str(tmp_path / "x")])


def _covariances_are_sound(trajectory):
    C = trajectory.covs
    return (
        np.isfinite(trajectory.poses).all()
        and np.isfinite(C).all()
        and np.abs(C - np.swapaxes(C, 1, 2)).max() <= 1e-12 * np.abs(C).max()
        and (np.linalg.eigvalsh(C)[:, 0] > 0).all()
    )


def test_every_corner_of_the_log_variance_range_gives_sound_covariances(sequence):
    p, _, _ = sequence
    n = len(p)
    blocks = (LOG_VAR_RANGE["translation"], LOG_VAR_RANGE["rotation"])
    for corner in itertools.product(*blocks, *blocks):
        q = dataclasses.replace(p, apr_log_var=np.tile(corner[:2], (n, 1)), rpr_log_var=np.tile(corner[2:], (n - 1, 1)))
        for noise in ("fixed", "adaptive"):
            for method in (filter_sequence, smooth_sequence):
                assert _covariances_are_sound(method(q, noise=noise)), (corner, noise, method.__name__)


def test_the_smoother_bound_holds_where_the_transports_fail_and_is_idle_elsewhere(sequence, monkeypatch):
    p, _, _ = sequence
    n = len(p)
    vague_rotation = 2 * np.log(np.pi)
    q = dataclasses.replace(
        p,
        apr_log_var=np.tile([-20.0, vague_rotation], (n, 1)),
        rpr_log_var=np.tile([-20.0, vague_rotation], (n - 1, 1)),
    )
    filtered, smoothed = filter_sequence(q, noise="fixed"), smooth_sequence(q, noise="fixed")
    largest = np.linalg.eigvalsh(filtered.covs)[:, -1].max()
    assert np.linalg.eigvalsh(smoothed.covs)[:, -1].max() <= 1.5 * smoother.GROWTH_BOUND * largest
    # on a healthy run the compiled smoother (with the bound) equals the numpy one without it
    from vkfpos_filter._kernels.smoother import rts_smooth as compiled_rts_smooth
    from vkfpos_filter.fusion.backends import compiled_backend
    from vkfpos_filter.fusion.options import FilterOptions

    apr, valid, rpr = inputs.vector_inputs([p], 1.0, 1.0)
    forward = passes.run_forward(apr, valid, rpr, FilterOptions(noise="fixed"), True, compiled_backend())
    F, Q = passes.motion_terms(rpr, compiled_backend())
    arrays = (forward.X, forward.P, forward.X_prior, forward.P_prior, F, Q)
    _, bounded = compiled_rts_smooth(*arrays)
    monkeypatch.setattr(smoother, "GROWTH_BOUND", 1e300)
    _, unbounded = smoother.rts_smooth(*arrays)
    assert np.abs(bounded - unbounded).max() <= 1e-9 * np.abs(unbounded).max()


def test_fixed_noise_batches_run_in_chunks_with_the_same_results(sequence, monkeypatch):
    p, _, _ = sequence
    batch = [p, dataclasses.replace(p, apr_pose=p.apr_pose + 0.01), dataclasses.replace(p, rpr_pose=p.rpr_pose * 1.1)]
    whole = smooth_sequence(batch, noise="fixed")
    monkeypatch.setattr(passes, "WORKING_MEMORY", 1)  # one sequence a chunk
    chunked = smooth_sequence(batch, noise="fixed")
    for a, b in zip(whole, chunked, strict=True):
        assert np.array_equal(a.poses, b.poses) and np.array_equal(a.covs, b.covs)


def test_augmentation_values_are_checked():
    with pytest.raises(InputError, match="lighting"):
        Augmentation(lighting=float("nan"))
    with pytest.raises(InputError, match="motion_blur"):
        Augmentation(motion_blur=1.5)
    assert Augmentation(lighting=0.5, motion_blur=3, noise=0.1).noise == 0.1


def test_predictions_built_in_code_meet_the_same_checks(sequence):
    p, _, _ = sequence
    with pytest.raises(FileFormatError, match="`apr_pose` is NaN or inf at frame 3"):
        bad = p.apr_pose.copy()
        bad[3, 0] = np.nan
        Predictions(p.timestamps, bad, p.apr_log_var, p.rpr_pose, p.rpr_log_var)


def test_predictions_changed_in_code_name_the_object_not_the_file(tmp_path, sequence):
    """dataclasses.replace on loaded predictions names the Predictions (and where they came from), not the
    file as if it held the bad rows; a bad file is still named as the file."""
    from vkfpos_filter.data.predictions import load_predictions

    p, _, _ = sequence
    save_predictions(tmp_path / "p.npz", p)
    loaded = load_predictions(tmp_path / "p.npz")
    with pytest.raises(FileFormatError, match=r"^Predictions \(source '.*p\.npz'\): `rpr_valid` has shape \(3,\)"):
        dataclasses.replace(loaded, rpr_valid=np.ones(3, bool))
    np.savez(tmp_path / "bad.npz", **{**{k: v for k, v in p.to_dict().items() if v is not None},
                                       "rpr_valid": np.ones(3, bool)})  # fmt: skip
    with pytest.raises(FileFormatError, match=r"bad\.npz: `rpr_valid` has shape \(3,\)"):
        load_predictions(tmp_path / "bad.npz")


def test_messages_say_what_is_wrong(tmp_path, sequence, capsys):
    """Flags of 2, a format_version of 2.5, `view` on a folder and on a pipe, and `--rerun ''`: each one line
    saying what is wrong (not "must be boolean", "must hold real numbers" or "no such recording")."""
    p, _, _ = sequence
    arrays = {k: v for k, v in p.to_dict().items() if v is not None}
    flags = np.ones(len(p) - 1, np.int64)
    flags[7] = 2
    np.savez(tmp_path / "twos.npz", **{**arrays, "rpr_valid": flags})
    np.savez(tmp_path / "version.npz", **{**arrays, "format_version": np.array(2.5)})
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    save_predictions(tmp_path / "p.npz", p)
    out = ["-o", str(tmp_path / "a.tum")]
    cases = [
        (["filter", str(tmp_path / "twos.npz"), *out], "must be boolean (or 0 and 1), got 2 at index 7"),
        (["filter", str(tmp_path / "version.npz"), *out], "`format_version` must hold integers"),
        (["view", str(tmp_path)], "a folder, not a recording"),
        (["view", str(pipe)], "a device or a pipe, not a recording"),
        (["filter", str(tmp_path / "p.npz"), "-o", str(tmp_path / "a.tum"), "--rerun", ""], "--rerun '': expected"),
    ]  # fmt: skip
    for argv, message in cases:
        assert main(argv) == 1, argv
        assert message in _one_line_error(capsys)
    assert not (tmp_path / "a.tum").exists()
