"""Small ONNX models of the vkfpos contract, built with onnx.helper for the tests.

The encoder's feature is the per-channel mean of the normalized image (D = 3);
heads are affine maps of features, so every output is a known function of the
pixels.
"""

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
A_APR = np.array([[1.0, 0.0, 0.0, 0.1, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0, 0.2, 0.0], [0.0, 0.0, 3.0, 0.0, 0.0, 0.3]])
B_APR = np.array([0.5, -0.5, 1.0, 0.01, 0.02, 0.03])
A_RPR = 0.5 * A_APR
LOG_VAR = {"block": np.array([-2.0, -6.0]), "axis": np.array([-2.0, -2.5, -3.0, -6.0, -6.5, -7.0]), "none": None}

PREPROCESSING = {
    "vkfpos.resize": "exact=12x16",
    "vkfpos.crop": "none",
    "vkfpos.pixel_mean": "0.5 0.4 0.3",
    "vkfpos.pixel_std": "0.25 0.2 0.5",
}


def output_meta(rotation="rotvec", log_var="block", t_mean="0 0 0", t_std="1 1 1"):
    return {
        "vkfpos.rotation": rotation,
        "vkfpos.log_var": log_var,
        "vkfpos.translation_mean": t_mean,
        "vkfpos.translation_std": t_std,
    }


def _const(name, value):
    return numpy_helper.from_array(np.asarray(value, np.float32), name)


def _save(path, nodes, inputs, outputs, initializers, metadata):
    graph = helper.make_graph(nodes, "g", inputs, outputs, initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _image_input(name):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N", 3, "H", "W"])


def _feature(name):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N", 3])


def _pose_outputs(log_var):
    """pose, and log_var unless the layout is "none" (a pose-only network)."""
    outputs = [helper.make_tensor_value_info("pose", TensorProto.FLOAT, ["N", 6])]
    if LOG_VAR[log_var] is not None:
        outputs.append(helper.make_tensor_value_info("log_var", TensorProto.FLOAT, ["N", len(LOG_VAR[log_var])]))
    return outputs


def _head_nodes(source, A, log_var):
    """pose = source @ A + b; log_var = source @ 0 + c (none for a pose-only network)."""
    nodes, inits = [helper.make_node("Gemm", [source, "A", "b"], ["pose"])], [_const("A", A), _const("b", B_APR)]
    values = LOG_VAR[log_var]
    if values is not None:
        nodes.append(helper.make_node("Gemm", [source, "Z", "c"], ["log_var"]))
        inits += [_const("Z", np.zeros((3, len(values)))), _const("c", values)]
    return nodes, inits


def encoder(path, metadata=None):
    nodes = [helper.make_node("ReduceMean", ["image"], ["feature"], axes=[2, 3], keepdims=0)]
    meta = {"vkfpos.role": "encoder", "vkfpos.version": "1", **PREPROCESSING, **(metadata or {})}
    return _save(path, nodes, [_image_input("image")], [_feature("feature")], [], meta)


def apr_head(path, log_var="block", **meta):
    nodes, inits = _head_nodes("feature", A_APR, log_var)
    metadata = {"vkfpos.role": "apr_head", **output_meta(log_var=log_var, **meta)}
    return _save(path, nodes, [_feature("feature")], _pose_outputs(log_var), inits, metadata)


def rpr_head(path, log_var="block", **meta):
    nodes, inits = _head_nodes("delta", A_RPR, log_var)
    nodes.insert(0, helper.make_node("Sub", ["feature_curr", "feature_prev"], ["delta"]))
    metadata = {"vkfpos.role": "rpr_head", **output_meta(log_var=log_var, **meta)}
    inputs = [_feature("feature_prev"), _feature("feature_curr")]
    return _save(path, nodes, inputs, _pose_outputs(log_var), inits, metadata)


def apr_full(path, log_var="block", **meta):
    nodes, inits = _head_nodes("feature", A_APR, log_var)
    nodes.insert(0, helper.make_node("ReduceMean", ["image"], ["feature"], axes=[2, 3], keepdims=0))
    metadata = {"vkfpos.role": "apr", **PREPROCESSING, **output_meta(log_var=log_var, **meta)}
    return _save(path, nodes, [_image_input("image")], _pose_outputs(log_var), inits, metadata)


def rpr_full(path, log_var="block", **meta):
    nodes, inits = _head_nodes("delta", A_RPR, log_var)
    nodes[:0] = [
        helper.make_node("ReduceMean", ["image_prev"], ["f_prev"], axes=[2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["image_curr"], ["f_curr"], axes=[2, 3], keepdims=0),
        helper.make_node("Sub", ["f_curr", "f_prev"], ["delta"]),
    ]
    metadata = {"vkfpos.role": "rpr", **PREPROCESSING, **output_meta(log_var=log_var, **meta)}
    inputs = [_image_input("image_prev"), _image_input("image_curr")]
    return _save(path, nodes, inputs, _pose_outputs(log_var), inits, metadata)


def shared_set(folder, **meta):
    folder.mkdir(parents=True, exist_ok=True)
    encoder(folder / "encoder.onnx")
    apr_head(folder / "apr_head.onnx", **meta)
    rpr_head(folder / "rpr_head.onnx", **meta)
    return folder


def full_set(folder, **meta):
    folder.mkdir(parents=True, exist_ok=True)
    apr_full(folder / "apr.onnx", **meta)
    rpr_full(folder / "rpr.onnx", **meta)
    return folder
