"""`vkfpos quantize` on a small convolutional model set built with onnx.helper: the result keeps its metadata,
runs through `vkfpos run`, and its predictions stay close to the float model's."""

import json

import _onnx_models as build
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from vkfpos_filter.cli import main
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.workflows.quantization import calibration_frames, quantize_models, trunk_nodes


def _conv_encoder(path):
    """image -> Conv 3x3 (8 channels) -> Relu -> Conv 3x3 (8) -> Relu -> mean over pixels: feature (N, 8)."""
    rng = np.random.default_rng(0)
    inits = [
        build._const("w1", rng.normal(0, 0.5, (8, 3, 3, 3))),
        build._const("b1", rng.normal(0, 0.1, 8)),
        build._const("w2", rng.normal(0, 0.3, (8, 8, 3, 3))),
        build._const("b2", rng.normal(0, 0.1, 8)),
    ]
    nodes = [
        helper.make_node("Conv", ["image", "w1", "b1"], ["c1"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("Conv", ["r1", "w2", "b2"], ["c2"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c2"], ["r2"]),
        helper.make_node("ReduceMean", ["r2"], ["feature"], axes=[2, 3], keepdims=0),
    ]
    meta = {"vkfpos.role": "encoder", "vkfpos.version": "1", **build.PREPROCESSING}
    feature = helper.make_tensor_value_info("feature", TensorProto.FLOAT, ["N", 8])
    return build._save(path, nodes, [build._image_input("image")], [feature], inits, meta)


def _head(path, role, inputs):
    rng = np.random.default_rng(1)
    A, b = rng.normal(0, 0.5, (8, 6)), rng.normal(0, 0.1, 6)
    nodes, inits = [], [build._const("A", A), build._const("b", b), build._const("Z", np.zeros((8, 2))),
                        build._const("c", [-2.0, -5.0])]  # fmt: skip
    source = inputs[0]
    if len(inputs) == 2:
        nodes.append(helper.make_node("Sub", [inputs[1], inputs[0]], ["d"]))
        source = "d"
    nodes += [
        helper.make_node("Gemm", [source, "A", "b"], ["pose"]),
        helper.make_node("Gemm", [source, "Z", "c"], ["log_var"]),
    ]
    ins = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", 8]) for n in inputs]
    outs = [helper.make_tensor_value_info("pose", TensorProto.FLOAT, ["N", 6]),
            helper.make_tensor_value_info("log_var", TensorProto.FLOAT, ["N", 2])]  # fmt: skip
    return build._save(path, nodes, ins, outs, inits, {"vkfpos.role": role, **build.output_meta()})


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("q")
    models = root / "fp32"
    models.mkdir()
    _conv_encoder(models / "encoder.onnx")
    _head(models / "apr_head.onnx", "apr_head", ["feature"])
    _head(models / "rpr_head.onnx", "rpr_head", ["feature_prev", "feature_curr"])
    data = write_dataset(root / "data", frames=24, sequences=1, seed=3, size=(32, 24), progress=False)
    return root, models, data


@pytest.mark.parametrize(
    "format, written, node",
    [(None, "int8 static QOperator of the convolutional trunk: u8 activations, asymmetric s8", "QLinearConv"),
     ("qdq", "int8 static QDQ of the convolutional trunk: u8 activations, symmetric s8", "QuantizeLinear")],
)  # fmt: skip
def test_quantize_keeps_the_metadata_runs_and_stays_close(setup, capsys, format, written, node):
    root, models, data = setup
    out = root / f"int8-{format}"
    chosen = [] if format is None else ["--format", format]
    assert main(["quantize", str(models), "-o", str(out), "--calibration", str(data), "--frames", "16",
                 "--json", str(root / f"report-{format}.json"), *chosen]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "encoder.onnx:" in printed and "feature cosine" in printed and "APR poses change by" in printed
    report = json.loads((root / f"report-{format}.json").read_text())
    assert report["frames"] == 16 and report["report_frames"] == 24  # calibrated on 16, compared on all 24
    assert "RPR steps change by" in printed and "EKF median error" in printed  # the data has ground truth
    encoder = onnx.load(str(out / "encoder.onnx"))
    meta = {p.key: p.value for p in encoder.metadata_props}
    assert meta["vkfpos.role"] == "encoder" and meta["vkfpos.resize"] == "exact=12x16"
    assert meta["vkfpos.quantized"].startswith(written)
    assert any(n.op_type == node for n in encoder.graph.node)
    dequantized = {o for n in encoder.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    float_convs = [n.input[0] for n in encoder.graph.node if n.op_type == "Conv" and n.input[0] not in dequantized]
    assert float_convs == ["image"]  # the convolution on the image stays float, the other is quantized
    assert (out / "apr_head.onnx").read_bytes() == (models / "apr_head.onnx").read_bytes()  # heads copied
    sequence = open_dataset(data)[0]
    fp32, int8 = (predict(sequence, load_models(m), progress=False) for m in (models, out))
    scale = np.abs(fp32.apr_pose).max()
    apr_change = int8.apr_pose - fp32.apr_pose
    assert np.abs(apr_change).max() < 0.05 * scale  # int8 rounding, nothing worse
    # both heads are the same linear map, the RPR's of the feature difference: its change is the change of
    # the two frames' APR outputs and nothing else (a relative bound would depend on the CPU's int8 kernels)
    rpr_change = int8.rpr_pose - fp32.rpr_pose
    np.testing.assert_allclose(rpr_change, apr_change[1:] - apr_change[:-1], rtol=0, atol=1e-5 * scale)
    assert main(["run", "--models", str(out), str(data), "-o", str(root / f"q-{format}.tum"), "--quiet"]) == 0
    assert len(read_trajectory(root / f"q-{format}.tum")) == 24


def test_quantize_refuses_a_non_empty_target_and_too_few_frames(setup, capsys):
    root, models, data = setup
    (root / "full").mkdir(exist_ok=True)
    (root / "full" / "x.onnx").write_bytes(b"")
    assert main(["quantize", str(models), "-o", str(root / "full"), "--calibration", str(data)]) == 1
    assert "is not empty" in capsys.readouterr().err
    few = write_dataset(root / "few", frames=4, sequences=1, seed=3, size=(32, 24), progress=False)
    assert main(["quantize", str(models), "-o", str(root / "new"), "--calibration", str(few)]) == 1
    assert "calibration needs at least 8" in capsys.readouterr().err


def test_the_trunk_is_the_convolutions_and_what_joins_them_not_what_runs_beside_them():
    """A normalization and a convolution on the image (float), then Conv -> Relu -> MaxPool -> Conv, a
    residual Add of two trunk outputs, and beside them an image statistic with an Add of a constant and a
    Relu of a non-trunk input: only those five are trunk."""
    nodes = [
        helper.make_node("Sub", ["image", "w1"], ["normalized"], name="normalize"),
        helper.make_node("Conv", ["normalized", "w1"], ["c0"], name="stem"),
        helper.make_node("Conv", ["c0", "w1"], ["c1"], name="conv1"),
        helper.make_node("Relu", ["c1"], ["r1"], name="relu1"),
        helper.make_node("MaxPool", ["r1"], ["m1"], name="pool1", kernel_shape=[1, 1]),
        helper.make_node("Conv", ["m1", "w2"], ["c2"], name="conv2"),
        helper.make_node("Add", ["c2", "m1"], ["a1"], name="residual"),
        helper.make_node("ReduceMean", ["image"], ["g"], name="grey", keepdims=1),
        helper.make_node(
            "Constant", [], ["eps"], name="eps", value=helper.make_tensor("e", TensorProto.FLOAT, [], [1e-6])
        ),
        helper.make_node("Add", ["g", "eps"], ["g1"], name="beside"),
        helper.make_node("Relu", ["g1"], ["g2"], name="beside_relu"),
        helper.make_node("Add", ["a1", "g2"], ["out"], name="joined"),
    ]
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, 4, 4])
    out = helper.make_tensor_value_info("out", TensorProto.FLOAT, None)
    weights = [build._const("w1", np.ones((3, 3, 1, 1))), build._const("w2", np.ones((3, 3, 1, 1)))]
    graph = helper.make_graph(nodes, "g", [image], [out], weights)
    assert trunk_nodes(graph) == ["conv1", "relu1", "pool1", "conv2", "residual"]


def test_quantize_warns_where_int8_ran_slower(setup, capsys, monkeypatch):
    """The timings are the CPU's: a model that int8 slowed down gets a plain warning, a faster one none."""
    root, models, data = setup
    timing = {"fp32_ms_per_frame": 1.0, "feature_cosine": 0.99999}
    report = {"models": {"encoder.onnx": {**timing, "int8_ms_per_frame": 1.25, "speedup": 0.8},
                         "apr_head.onnx": {**timing, "int8_ms_per_frame": 0.5, "speedup": 2.0}},
              "report_frames": 24, "apr_change_m": 0.01, "apr_change_deg": 0.1}  # fmt: skip
    monkeypatch.setattr("vkfpos_filter.workflows.quantization.quantize_models", lambda *args, **kwargs: report)
    assert main(["quantize", str(models), "-o", str(root / "slow"), "--calibration", str(data)]) == 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and warnings[0].startswith("warning: encoder.onnx: int8 ran slower than fp32")


def test_calibration_frames_are_spread_over_the_sequences(setup, monkeypatch):
    """Evenly spaced, first and last included, each once, over the sequences end to end; and they are the frames
    quantize_models reads."""
    assert calibration_frames(300, 32).tolist() == [round(k * 299 / 31) for k in range(32)]
    assert calibration_frames(10, 64).tolist() == list(range(10))
    root, models, data = setup
    sequence = open_dataset(data)[0]
    read = []
    original = type(sequence).read_image
    monkeypatch.setattr(type(sequence), "read_image", lambda self, i: read.append((self.name, i)) or original(self, i))
    quantize_models(models, root / "spread", sequence, frames=8)
    assert [i for _, i in read[:8]] == calibration_frames(24, 8).tolist() == [0, 3, 7, 10, 13, 16, 20, 23]
    two = open_dataset(write_dataset(root / "two", frames=12, sequences=2, seed=4, size=(32, 24), progress=False))
    read.clear()
    quantize_models(models, root / "spread-two", two, frames=8)  # frames 0, 3, 7, 10 | 13, 16, 20, 23 end to end
    assert read[:8] == [(two[0].name, i) for i in (0, 3, 7, 10)] + [(two[1].name, i) for i in (1, 4, 8, 11)]


def test_quantize_calibrates_on_every_sequence_or_on_a_split(setup, capsys):
    root, models, _ = setup
    data = write_dataset(root / "split", frames=12, sequences=2, seed=4, size=(32, 24), progress=False)
    train, test = open_dataset(data, "train"), open_dataset(data, "test")
    assert main(["quantize", str(models), "-o", str(root / "every"), "--calibration", str(data), "--frames", "8"]) == 0
    assert f"on 8 frames spread over 2 sequences of {data}" in capsys.readouterr().out
    assert main(["quantize", str(models), "-o", str(root / "test-split"), "--calibration", str(data), "--split", "test",
                 "--frames", "8"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert f"on 8 frames spread over {test[0].name}" in printed and f"of {test[0].name}:" in printed
    assert len(train) == len(test) == 1 and train[0].name != test[0].name
