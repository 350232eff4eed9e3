"""Editing exported ONNX graphs (needs the onnx package): what a model's inputs and outputs are, renaming them
to the contract's names, and the nodes that make a model's outputs random (a Dropout left in training
mode, as ``F.dropout(x, training=True)`` in AtLoc and PoseNet exports it)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import ModelError

if TYPE_CHECKING:
    import onnx

__all__ = ["graph_io", "rename_tensors", "random_nodes", "map_names", "RANDOM_OPS"]

#: Operators whose outputs are random at inference.
RANDOM_OPS = ("RandomNormal", "RandomNormalLike", "RandomUniform", "RandomUniformLike", "Bernoulli", "Multinomial")


def _shape(value):
    dims = value.type.tensor_type.shape.dim
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or None) for d in dims]


def graph_io(model: onnx.ModelProto) -> tuple[list[tuple[str, list]], list[tuple[str, list]]]:
    """([(name, shape)] of the inputs that are not weights, [(name, shape)] of the outputs); a shape lists
    ints for static dimensions and names (or None) for dynamic ones."""
    weights = {init.name for init in model.graph.initializer}
    inputs = [(v.name, _shape(v)) for v in model.graph.input if v.name not in weights]
    return inputs, [(v.name, _shape(v)) for v in model.graph.output]


def rename_tensors(model: onnx.ModelProto, mapping: dict[str, str]) -> None:
    """Rename tensors in place (graph inputs, outputs, node inputs/outputs and value infos), old -> new."""
    taken = {name for node in model.graph.node for name in (*node.input, *node.output)}
    taken |= {v.name for v in (*model.graph.input, *model.graph.output)}
    clash = sorted(new for old, new in mapping.items() if new != old and new in taken and new not in mapping)
    if clash:
        raise ModelError(f"cannot rename to {', '.join(clash)}: the graph already has a tensor of that name")
    for node in model.graph.node:
        node.input[:] = [mapping.get(name, name) for name in node.input]
        node.output[:] = [mapping.get(name, name) for name in node.output]
    for value in (*model.graph.input, *model.graph.output, *model.graph.value_info):
        value.name = mapping.get(value.name, value.name)


def _constant_true(model, name):
    from onnx import numpy_helper

    for init in model.graph.initializer:
        if init.name == name:
            return bool(numpy_helper.to_array(init).all())
    for node in model.graph.node:
        if node.op_type == "Constant" and name in node.output:
            value = next((a for a in node.attribute if a.name == "value"), None)
            return value is not None and bool(numpy_helper.to_array(value.t).all())
    return True  # computed at run time: it may be true


def random_nodes(model: onnx.ModelProto) -> list[str]:
    """Sentences naming the nodes whose outputs are random at inference (empty for a deterministic model)."""
    found = []
    for node in model.graph.node:
        label = node.name or node.output[0]
        if node.op_type == "Dropout" and len(node.input) > 2 and node.input[2] and _constant_true(model, node.input[2]):
            found.append(
                f"node {label!r} is a Dropout in training mode: the outputs are random; export with model.eval() "
                "and F.dropout(x, training=self.training)"
            )
        elif node.op_type in RANDOM_OPS:
            found.append(f"node {label!r} ({node.op_type}) makes the outputs random")
    return found


def map_names(
    have: list[tuple[str, list]], wanted: tuple[str, ...], given: list[str] | None, kind: str
) -> tuple[dict[str, str], list[str]]:
    """The renaming (old -> new) of ``have`` [(name, shape)] to the contract names ``wanted``.

    ``given`` (names in the order of ``wanted``, or None) says which is which; otherwise names that already
    fit are kept, and equal counts map in order, except that two outputs map by width (6: the pose, 2:
    a block log-variance). Returns (mapping, problems).
    """
    names = [name for name, _ in have]
    if given is not None:
        unknown = [name for name in given if name not in names]
        if unknown or len(given) != len(wanted):
            return {}, [
                f"--{kind}s {','.join(given)}: expected {len(wanted)} of the model's {kind}s ({', '.join(names)})"
            ]
        return dict(zip(given, wanted, strict=True)), []
    if set(wanted) <= set(names):
        return {}, []
    if len(names) != len(wanted):
        return {}, [
            f"the model has {kind}s {', '.join(names) or 'none'}; the contract needs {', '.join(wanted)}: "
            f"say which with --{kind}s {','.join(wanted).upper()}"
        ]
    if wanted == ("pose", "log_var"):
        widths = [shape[-1] if shape else None for _, shape in have]
        if sorted(w for w in widths if isinstance(w, int)) == [2, 6]:
            pose = widths.index(6)
            return {names[pose]: "pose", names[1 - pose]: "log_var"}, []
        return {}, [
            f"outputs {names[0]} {have[0][1]} and {names[1]} {have[1][1]}: which is the pose? say --outputs "
            "POSE,LOG_VAR"
        ]
    return dict(zip(names, wanted, strict=True)), []
