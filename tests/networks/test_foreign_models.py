"""Networks as users export them (a plain ``torch.onnx.export``): inputs named ``input.1``, an output named
``output``, a static batch of 1, logq rotations, no log-variance, an RPR with its own preprocessing —
annotated without being told the names, then run in all three modes."""

import _onnx_models as build
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from vkfpos_filter.cli import main
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.lie import se3
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.networks.preprocessing import preprocess

A = build.A_APR
B = np.array([0.5, -0.5, 1.0, 0.01, 0.02, 0.03])


def _plain_apr(path, size=(12, 16), dropout=False):
    """pose = mean over pixels of the image (per channel) @ A + B, as input.1 [1, 3, H, W] -> output [1, 6]."""
    nodes = [helper.make_node("ReduceMean", ["input.1"], ["f"], axes=[2, 3], keepdims=0)]
    inits = [build._const("A", A), build._const("B", B)]
    source = "f"
    if dropout:  # F.dropout(x, training=True) as AtLoc and PoseNet export it
        inits.append(onnx.numpy_helper.from_array(np.array(True), "training"))
        inits.append(build._const("ratio", np.array(0.5)))
        nodes.append(helper.make_node("Dropout", ["f", "ratio", "training"], ["fd"]))
        source = "fd"
    nodes.append(helper.make_node("Gemm", [source, "A", "B"], ["output"]))
    inputs = [helper.make_tensor_value_info("input.1", TensorProto.FLOAT, [1, 3, *size])]
    outputs = [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, 6])]
    return build._save(path, nodes, inputs, outputs, inits, {})


def _plain_rpr(path, size):
    """pose = (mean(b) - mean(a)) @ A/2 + B, inputs a, b [N, 3, H, W] (static H, W: its own preprocessing)."""
    nodes = [
        helper.make_node("ReduceMean", ["a"], ["fa"], axes=[2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["b"], ["fb"], axes=[2, 3], keepdims=0),
        helper.make_node("Sub", ["fb", "fa"], ["d"]),
        helper.make_node("Gemm", ["d", "A", "B"], ["out"]),
    ]
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", 3, *size]) for n in ("a", "b")]
    outputs = [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["N", 6])]
    return build._save(path, nodes, inputs, outputs, [build._const("A", A / 2), build._const("B", B)], {})


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    write_dataset(root, frames=8, sequences=1, seed=6, size=(32, 24), progress=False)
    return root


@pytest.fixture(scope="module")
def annotated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("models")
    raw = tmp_path_factory.mktemp("raw")
    common = ["--rotation", "logq", "--pixel-mean", "0.5,0.4,0.3", "--pixel-std", "0.25,0.2,0.5"]
    assert main(["annotate", str(_plain_apr(raw / "atloc.onnx")), "-o", str(folder / "apr.onnx"), "--role", "apr",
                 "--resize", "exact=12x16", *common]) == 0  # fmt: skip
    assert main(["annotate", str(_plain_rpr(raw / "rpr.onnx", (6, 8))), "-o", str(folder / "rpr.onnx"),
                 "--role", "rpr", "--resize", "exact=6x8", *common]) == 0  # fmt: skip
    return folder


def test_annotate_maps_the_names_without_being_told(annotated, capsys):
    graph = onnx.load(str(annotated / "apr.onnx")).graph
    assert [i.name for i in graph.input if i.name not in {w.name for w in graph.initializer}] == ["image"]
    assert [o.name for o in graph.output] == ["pose"]
    meta = {p.key: p.value for p in onnx.load(str(annotated / "apr.onnx")).metadata_props}
    assert meta["vkfpos.log_var"] == "none" and meta["vkfpos.rotation"] == "logq"
    rpr = onnx.load(str(annotated / "rpr.onnx")).graph
    assert [i.name for i in rpr.input][:2] == ["image_prev", "image_curr"] and rpr.output[0].name == "pose"
    assert main(["inspect", str(annotated)]) == 0
    assert "set: full models with an RPR" in capsys.readouterr().out


def test_decoded_values_equal_a_hand_computation_and_each_model_gets_its_own_preprocessing(annotated, data):
    models = load_models(annotated)
    assert models.apr.static_batch == 1
    sequence = open_dataset(data)[0]
    p = predict(sequence, models, batch=4, progress=False)
    images = [sequence.read_image(i) for i in range(len(sequence))]
    for k in (0, 5):
        x = preprocess(images[k], models.apr.spec)  # 12 x 16
        u = x.mean(axis=(1, 2)) @ A + B
        assert np.allclose(p.apr_pose[k, :3], u[:3], atol=1e-5)
        assert np.allclose(p.apr_pose[k, 3:], 2 * u[3:], atol=1e-5)  # logq: phi = 2 u
    small = [preprocess(image, models.rpr.spec) for image in images]  # 6 x 8, the RPR's own
    assert small[0].shape == (3, 6, 8)
    u = (small[3].mean(axis=(1, 2)) - small[2].mean(axis=(1, 2))) @ (A / 2) + B
    assert np.allclose(p.rpr_pose[2, :3], u[:3], atol=1e-5) and np.allclose(p.rpr_pose[2, 3:], 2 * u[3:], atol=1e-5)
    assert p.apr_log_var is None and p.rpr_log_var is None


def test_all_three_modes_run_and_an_apr_alone_too(annotated, data, tmp_path, capsys):
    for mode in ("single", "filter", "smooth"):
        out = tmp_path / f"{mode}.tum"
        assert main(["run", "--models", str(annotated), str(data), "-o", str(out), "--mode", mode, "--quiet"]) == 0
        assert len(read_trajectory(out)) == 8
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "apr.onnx").write_bytes((annotated / "apr.onnx").read_bytes())
    for mode in ("single", "filter", "smooth"):
        assert main(["run", "--models", str(alone), str(data), "-o", str(tmp_path / "a.tum"), "--mode", mode,
                     "--quiet"]) == 0  # fmt: skip
        assert np.isfinite(se3.to_pose_vector(read_trajectory(tmp_path / "a.tum").poses)).all()


def test_a_model_that_does_not_fit_is_not_written_and_every_problem_is_named(tmp_path, capsys):
    raw = _plain_apr(tmp_path / "atloc.onnx", size=(256, 256), dropout=True)
    out = tmp_path / "apr.onnx"
    assert main(["annotate", str(raw), "-o", str(out), "--role", "apr", "--resize", "shorter_side=256"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "apr.onnx not written" in err
    assert "static 256x256 but resize shorter_side=256 without a crop" in err  # with the fix it needs
    assert "crop center=256x256" in err and "Dropout in training mode" in err  # both problems at once
    assert not out.exists()
    # inspect lists them too, one a line
    build_meta = tmp_path / "meta.onnx"
    model = onnx.load(str(raw))
    for key, value in {
        "vkfpos.role": "apr",
        "vkfpos.resize": "shorter_side=256",
        "vkfpos.pixel_mean": "0 0 0",
        "vkfpos.pixel_std": "1 1 1",
        "vkfpos.rotation": "rotvec",
        "vkfpos.log_var": "block",
    }.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(build_meta))
    assert main(["inspect", str(build_meta)]) == 1
    problems = [line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("problem:")]
    assert len(problems) == 4  # input name, static size, output name, Dropout
    # an ambiguous pair of outputs asks which is which
    two = build.apr_head(tmp_path / "axis.onnx", log_var="axis")
    renamed = onnx.load(str(two))
    for node in renamed.graph.node:
        node.output[:] = [{"pose": "o1", "log_var": "o2"}.get(n, n) for n in node.output]
    for value in renamed.graph.output:
        value.name = {"pose": "o1", "log_var": "o2"}[value.name]
    onnx.save(renamed, str(tmp_path / "ambiguous.onnx"))
    assert main(["annotate", str(tmp_path / "ambiguous.onnx"), "-o", str(tmp_path / "x.onnx"), "--role",
                 "apr_head"]) == 1  # fmt: skip
    assert "which is the pose? say --outputs POSE,LOG_VAR" in capsys.readouterr().err
    assert main(["annotate", str(tmp_path / "ambiguous.onnx"), "-o", str(tmp_path / "x.onnx"), "--role",
                 "apr_head", "--outputs", "o1,o2"]) == 0  # fmt: skip
