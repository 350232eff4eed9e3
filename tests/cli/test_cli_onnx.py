"""`vkfpos run`, `inspect` and `annotate` with small ONNX models (no torch)."""

import _onnx_models as build
import numpy as np
import onnx

from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import load_predictions
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.fusion.sequences import smooth_sequence


def test_run_writes_one_trajectory_per_sequence(tmp_path, capsys):
    data = write_dataset(tmp_path / "data", frames=6, sequences=3, seed=2, size=(32, 24), progress=False)
    models = build.shared_set(tmp_path / "models")
    out = tmp_path / "out.tum"
    assert (
        main(
            [
                "run",
                "--models",
                str(models),
                str(data),
                "-o",
                str(out),
                "--predictions",
                str(tmp_path / "pred.npz"),
                "--quiet",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "single-shot (APR)" in text and "temporal (EKF)" in text and "smoother" in text
    for n in (1, 2, 3):
        assert len(read_trajectory(tmp_path / f"out_seq-0{n}.tum")) == 6  # not out_data_seq-01.tum
        assert load_predictions(tmp_path / f"pred_seq-0{n}.npz").gt_pose is not None
    assert (
        main(
            [
                "run",
                "--models",
                str(models),
                str(data),
                "-o",
                str(tmp_path / "test.tum"),
                "--split",
                "test",
                "--mode",
                "smooth",
                "--quiet",
            ]
        )
        == 0
    )
    assert len(read_trajectory(tmp_path / "test.tum")) == 6
    out = capsys.readouterr().out
    assert "wrote " + str(tmp_path / "test.tum") + " (smoother (RTS)) and its ground truth" in out
    assert "| smoother (RTS) (written) |" in out and "| temporal (EKF) |" in out
    # the ground truth written beside it takes the trajectory straight into eval
    gt = tmp_path / "test_gt.tum"
    assert len(read_trajectory(gt)) == 6
    assert main(["eval", str(tmp_path / "test.tum"), str(gt)]) == 0
    assert main(["eval", str(tmp_path / "test.tum"), str(data / "seq-03")]) == 0  # a dataset sequence as GT
    evaluated = capsys.readouterr().out
    assert evaluated.count("6 matched frames") == 2


def test_run_skip_unreadable(tmp_path, capsys):
    data = write_dataset(tmp_path / "data", frames=5, sequences=1, seed=2, size=(32, 24), progress=False)
    (data / "seq-01" / "frame-000002.color.png").write_bytes(b"")
    models = build.full_set(tmp_path / "models")
    args = ["run", "--models", str(models), str(data), "-o", str(tmp_path / "o.tum"), "--quiet"]
    assert main(args) == 1
    assert "frame-000002.color.png" in capsys.readouterr().err
    assert main(args + ["--skip-unreadable"]) == 0
    assert "1 unreadable image(s) skipped" in capsys.readouterr().out
    assert len(read_trajectory(tmp_path / "o.tum")) == 5


def test_inspect(tmp_path, capsys):
    models = build.shared_set(tmp_path / "models")
    assert main(["inspect", str(models)]) == 0
    out = capsys.readouterr().out
    assert "vkfpos.role = encoder" in out and "set: shared-encoder models with an RPR" in out
    assert "input  feature_prev" in out
    build._save(tmp_path / "models" / "x.onnx", *_plain_encoder(), {})
    assert main(["inspect", str(tmp_path / "models" / "x.onnx")]) == 1
    assert "problem:" in capsys.readouterr().out


def _plain_encoder():
    from onnx import helper

    nodes = [helper.make_node("ReduceMean", ["image"], ["feature"], axes=[2, 3], keepdims=0)]
    return nodes, [build._image_input("image")], [build._feature("feature")], []


def test_annotate_reads_atloc_stats_files(tmp_path, capsys):
    plain = build._save(tmp_path / "plain.onnx", *_plain_encoder(), {})
    (tmp_path / "stats.txt").write_text("0.5 0.4 0.3\n0.04 0.09 0.16\n")  # row 2: variances
    out = tmp_path / "annotated.onnx"
    assert (
        main(
            [
                "annotate",
                str(plain),
                "-o",
                str(out),
                "--role",
                "encoder",
                "--pixel-stats",
                str(tmp_path / "stats.txt"),
                "--resize",
                "exact=12x16",
            ]
        )
        == 0
    )
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["vkfpos.role"] == "encoder"
    assert np.allclose([float(v) for v in meta["vkfpos.pixel_std"].split()], [0.2, 0.3, 0.4])
    assert main(["inspect", str(out)]) == 0
    # a pose head with AtLoc's pose_stats.txt (translation mean, then std) and logq rotations
    head = build.apr_head(tmp_path / "head.onnx")
    (tmp_path / "pose_stats.txt").write_text("1 2 3\n0.5 0.5 0.5\n")
    assert (
        main(
            [
                "annotate",
                str(head),
                "-o",
                str(tmp_path / "h2.onnx"),
                "--role",
                "apr_head",
                "--rotation",
                "logq",
                "--pose-stats",
                str(tmp_path / "pose_stats.txt"),
            ]
        )
        == 0
    )
    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "h2.onnx")).metadata_props}
    assert meta["vkfpos.rotation"] == "logq" and meta["vkfpos.translation_mean"] == "1 2 3"
    # the wrong role for the graph is reported
    assert main(["annotate", str(plain), "-o", str(tmp_path / "bad.onnx"), "--role", "apr"]) == 1
    err = capsys.readouterr().err
    assert "bad.onnx not written: output 'pose' must be [N, 6], got ['N', 3]" in err
    assert not (tmp_path / "bad.onnx").exists()


def test_annotate_refuses_to_write_over_its_model(tmp_path, capsys):
    plain = build._save(tmp_path / "plain.onnx", *_plain_encoder(), {})
    before = plain.read_bytes()
    assert main(["annotate", str(plain), "-o", str(plain), "--role", "encoder"]) == 1
    assert "would overwrite the input" in capsys.readouterr().err
    assert plain.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["plain.onnx"]


def test_annotate_reads_the_log_variance_layout_from_the_outputs(tmp_path, capsys):
    """A pose-only head (no log_var output, as PoseNet, MapNet and AtLoc are exported) is annotated
    log_var=none without being told, and then loads; one with a [N, 6] output is annotated axis."""
    for layout in ("none", "axis"):
        head = build.apr_head(tmp_path / f"{layout}.onnx", log_var=layout)
        out = tmp_path / f"{layout}-annotated.onnx"
        assert main(["annotate", str(head), "-o", str(out), "--role", "apr_head"]) == 0
        meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
        assert meta["vkfpos.log_var"] == layout
        assert main(["inspect", str(out)]) == 0


def test_run_smooths_only_what_it_writes_or_compares(tmp_path, monkeypatch):
    from vkfpos_filter.evaluation import methods

    data = write_dataset(tmp_path / "data", frames=6, sequences=1, seed=3, size=(32, 24), progress=False)
    folder = tmp_path / "images"
    folder.mkdir()
    for image in sorted((data / "seq-01").glob("*.color.png")):
        (folder / image.name).write_bytes(image.read_bytes())  # the frames without their poses
    models = build.full_set(tmp_path / "models")
    asked = []
    monkeypatch.setitem(methods._RUN, "smoother", lambda p, options: asked.append(1) or smooth_sequence(p, options))
    for source, mode, smooths in ((folder, "filter", False), (folder, "smooth", True), (data, "filter", True)):
        asked.clear()
        out = tmp_path / f"{source.name}-{mode}.tum"
        assert main(["run", "--models", str(models), str(source), "-o", str(out), "--mode", mode, "--quiet"]) == 0
        assert bool(asked) == smooths and len(read_trajectory(out)) == 6
