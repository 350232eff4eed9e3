"""Static int8 quantization of a model set's image networks (``vkfpos quantize``), with onnxruntime's own
tools, and what it changes.

The encoder (or the full APR and RPR models) is quantized with u8 activations and s8 weights (per channel
by default), calibrated on frames preprocessed exactly as each model declares; the heads stay float
(their cost is a few small matrix products). The metadata is kept and ``vkfpos.quantized``
says how the model was made, so ``vkfpos run --models OUT`` takes the result as it is.

By default only the convolutional trunk is quantized (``operators="trunk"``): the convolutions and the
Relu, Add and MaxPool nodes whose inputs all come from it, less the convolutions that read the image
itself. Those stay float because a u8 grid over the normalized pixels is not the pixels' own grid, and
its rounding follows the scene, so consecutive frames share it: with the demo encoder's first
convolution quantized too, its APR moved by 2.0 cm instead of 0.9 cm and the EKF's median error by up
to +5.0 % instead of +1.9 % (nine trajectories; ``benchmarks/RESULTS.md``). What follows the trunk
stays float: pooling, attention, projections, and anything computed on the image beside it (the demo
encoder's grey thumbnail, which its RPR reads to a fraction of a pixel: quantizing every operator moved
the demo RPR's steps by a third of their length, against 1 % with the trunk alone, for the same speed).
``operators="all"`` quantizes every operator onnxruntime can, the image's convolutions included: the
fastest form (on a ResNet34 with VNNI 3.9x, against 3.8x for the trunk when it still quantized them).

The format (``format``): "qoperator" (the default) writes QLinearConv and its kin with asymmetric weights
(a zero point per channel), which onnxruntime's CPU provider runs through its u8 x s8 matrix products:
on a ResNet34 at 256x341 on a two-core CPU with AVX-512 VNNI, 3.8x the float speed against 3.0x for QDQ
with symmetric weights (3.2x and 2.8x where onnxruntime's threads sleep between operators), at the same
feature cosine; on an AVX2 CPU without VNNI 1.6x against 1.6-1.7x (``benchmarks/RESULTS.md``). "qdq" writes
QuantizeLinear/DequantizeLinear pairs around float operators with symmetric weights, the form other
execution providers (TensorRT, OpenVINO) take.

The calibration frames are spread evenly over the sequences: consecutive frames show one stretch of a
scene, and activation ranges taken there clip elsewhere (on the demo room, calibrating on the first 64
frames of a trajectory cost the EKF up to +9.9 % median error on other trajectories, spread ones up to
+4.4 %). What changed is reported on a contiguous stretch from the first sequence's first frame
(``REPORT_FRAMES``, or the calibration frame count if larger), where the RPR's steps and the EKF mean
something.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._files import atomic_open
from ..datasets import Sequence
from ..errors import InputError
from ..lie import se3
from ..networks.contract import IMAGE_ROLES, PREFIX
from ..networks.onnx_models import load_models
from ..networks.preprocessing import preprocess

if TYPE_CHECKING:
    import onnx

    from .._typing import PathLike

__all__ = ["quantize_models", "calibration_frames", "trunk_nodes", "TRUNK_OPERATORS", "FORMATS", "REPORT_FRAMES",
           "MIN_CALIBRATION_FRAMES"]  # fmt: skip

#: The report compares fp32 and int8 on at least this many frames from the first sequence's start (all if
#: fewer).
REPORT_FRAMES = 300
#: Fewest calibration frames.
MIN_CALIBRATION_FRAMES = 8


def calibration_frames(length: int, count: int) -> np.ndarray:
    """Indices (count,) of ``count`` frames spread evenly over a sequence of ``length`` frames, first and
    last included (all of them where ``count >= length``)."""
    if count >= length:
        return np.arange(length)
    return np.unique(np.round(np.linspace(0.0, length - 1.0, count)).astype(int))


class _CalibrationFeeds:
    """onnxruntime's CalibrationDataReader protocol over preprocessed frames: ``get_next`` -> feed dict."""

    def __init__(self, feeds):
        self.feeds = iter(feeds)

    def get_next(self):
        return next(self.feeds, None)


def _feeds(model, images):
    """Calibration feeds of an image model: one frame (or one consecutive pair) at a time, as it declares."""
    x = [preprocess(image, model.spec)[None] for image in images]
    if model.spec.role == "rpr":
        return [{"image_prev": a, "image_curr": b} for a, b in zip(x[:-1], x[1:], strict=True)]
    return [{"image": a} for a in x]


#: The operators of a convolutional trunk besides its convolutions (see the module notes).
TRUNK_OPERATORS = ("Relu", "Add", "MaxPool")


def trunk_nodes(graph: onnx.GraphProto) -> list[str]:
    """Names of the nodes of an ONNX graph (topologically sorted, as ONNX requires) in its convolutional
    trunk: every Conv that reads the output of another convolution (not the image: see the module notes),
    and every node of :data:`TRUNK_OPERATORS` whose inputs are all trunk outputs or constants."""
    constants = {init.name for init in graph.initializer}
    constants |= {out for node in graph.node if node.op_type == "Constant" for out in node.output}
    convolved: set[str] = set()  # tensors computed through at least one convolution
    produced: set[str] = set()
    names = []
    for node in graph.node:
        inputs = [name for name in node.input if name and name not in constants]
        after_conv = any(name in convolved for name in inputs)
        stem = node.op_type == "Conv" and node.input[0] not in convolved
        if (node.op_type == "Conv" and not stem) or (
            node.op_type in TRUNK_OPERATORS and inputs and set(inputs) <= produced
        ):
            produced.update(node.output)
            names.append(node.name)
        if node.op_type == "Conv" or after_conv:
            convolved.update(node.output)
    return names


#: Quantization formats: (onnxruntime QuantFormat name, symmetric weights).
FORMATS = {"qoperator": ("QOperator", False), "qdq": ("QDQ", True)}


def _quantize(model, images, target, per_channel, operators, format):
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        quant_pre_process(str(model.path), str(prepared))
        chosen = None
        if operators == "trunk":
            graph = onnx.load(str(prepared))
            for i, node in enumerate(graph.graph.node):
                node.name = node.name or f"vkfpos_node_{i}"  # nodes are chosen by name
            onnx.save(graph, str(prepared))
            chosen = trunk_nodes(graph.graph)
            if not chosen:
                raise InputError(f"{model.path}: no convolution to quantize (try operators='all')")
        quantized = Path(scratch) / "quantized.onnx"
        quant_format, symmetric = FORMATS[format]
        quantize_static(
            str(prepared), str(quantized), _CalibrationFeeds(_feeds(model, images)),
            quant_format=QuantFormat[quant_format],
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=per_channel,
            nodes_to_quantize=chosen, extra_options={"WeightSymmetric": symmetric},
        )  # fmt: skip
        result = onnx.load(str(quantized))
    source = {p.key: p.value for p in onnx.load(str(model.path)).metadata_props}
    what = "the convolutional trunk" if operators == "trunk" else "every operator"
    weights = f"{'symmetric' if symmetric else 'asymmetric'} s8 {'per-channel' if per_channel else 'per-tensor'}"
    source[PREFIX + "quantized"] = (
        f"int8 static {quant_format} of {what}: u8 activations, {weights} weights, calibrated on {len(images)} frames"
    )
    del result.metadata_props[:]
    for key, value in source.items():
        entry = result.metadata_props.add()
        entry.key, entry.value = key, value

    with atomic_open(target, "wb") as file:
        file.write(result.SerializeToString())


def _per_frame_ms(model, feeds, repeat=3):
    """Best-of-``repeat`` milliseconds per frame of a model over the feeds, one call a frame."""
    best = np.inf
    for _ in range(repeat):
        began = time.perf_counter()
        for feed in feeds:
            model(**feed)
        best = min(best, (time.perf_counter() - began) / len(feeds))
    return 1e3 * best


def _check_arguments(source, target, frames, operators, format):
    """InputErrors for the options of :func:`quantize_models`, and for a target that is not a new or empty
    folder outside the models folder."""
    if operators not in ("trunk", "all"):
        raise InputError(f"`operators` must be 'trunk' or 'all', got {operators!r}")
    if format not in FORMATS:
        raise InputError(f"`format` must be one of {', '.join(FORMATS)}, got {format!r}")
    if int(frames) != frames or frames < MIN_CALIBRATION_FRAMES:
        least = MIN_CALIBRATION_FRAMES
        raise InputError(f"`frames` must be a whole number >= {least} (calibration frames), got {frames}")
    if (os.path.realpath(target) + os.sep).startswith(os.path.realpath(source) + os.sep):
        raise InputError(f"{target} is the models folder {source} or inside it: the quantized set goes elsewhere")
    if target.exists() and any(target.iterdir()):
        raise InputError(f"{target} is not empty: quantized models go into an empty or new folder")


def quantize_models(
    source: PathLike, target: PathLike, sequences: Sequence | list[Sequence], *, frames: int = 64,
    per_channel: bool = True, operators: str = "trunk", format: str = "qoperator", progress: bool = False,
) -> dict:  # fmt: skip
    """Quantize the image models of the set at ``source`` into the folder ``target``, calibrated on
    ``frames`` frames spread over ``sequences`` (dataset Sequences, or one; :func:`calibration_frames` over
    their frames end to end); heads are copied as they are.

    ``operators``: "trunk" (the convolutional trunk, see the module notes) or "all". ``format``: "qoperator"
    or "qdq" (see the module notes).

    Returns
    -------
    dict
        Per quantized model: ``ms_per_frame`` (float, int8), ``speedup``; for an encoder the mean feature
        cosine on the calibration frames; for the set, on the first ``report_frames`` frames of the first
        sequence, the median change of the APR poses (m, deg), of the RPR steps (m, deg, and in translation
        against the median step) and, where the sequence has poses, the median errors of the APR and of the
        EKF (fixed noise) with both sets.
    """
    source, target = Path(source), Path(target)
    _check_arguments(source, target, frames, operators, format)
    models = load_models(source, provider="CPUExecutionProvider", spinning=True)
    sequences = [sequences] if isinstance(sequences, Sequence) else list(sequences)
    images = _calibration_images(sequences, frames)
    count = len(images)
    target.mkdir(parents=True, exist_ok=True)
    files = [m for m in (models.encoder, models.apr_head, models.rpr_head, models.apr, models.rpr) if m is not None]
    for model in files:
        if model.spec.role in IMAGE_ROLES:
            _quantize(model, images, target / model.path.name, per_channel, operators, format)
        else:
            shutil.copyfile(model.path, target / model.path.name)
    quantized = load_models(target, provider="CPUExecutionProvider", spinning=True)
    shown = min(len(sequences[0]), max(count, REPORT_FRAMES))
    report: dict[str, Any] = {
        "frames": count, "report_frames": shown, "per_channel": per_channel, "operators": operators,
        "format": format, "models": {},
    }  # fmt: skip
    for model in files:
        if model.spec.role in IMAGE_ROLES:
            report["models"][model.path.name] = _speed_entry(model, getattr(quantized, model.spec.role), images)
    report.update(_pose_changes(sequences[0], shown, models, quantized, progress))
    return report


def _calibration_images(sequences, frames):
    """The calibration images: ``frames`` (at most) spread over the sequences' frames end to end."""
    starts = np.cumsum([0] + [len(q) for q in sequences])
    count = min(frames, int(starts[-1]))
    if count < MIN_CALIBRATION_FRAMES:
        names = ", ".join(q.name for q in sequences)
        raise InputError(f"{names}: {starts[-1]} frames; calibration needs at least {MIN_CALIBRATION_FRAMES}")
    chosen = calibration_frames(int(starts[-1]), count)
    owner = np.searchsorted(starts, chosen, side="right") - 1  # the sequence of each chosen frame
    return [sequences[s].read_image(int(i - starts[s])) for s, i in zip(owner, chosen, strict=True)]


def _speed_entry(model, twin, images):
    """One quantized model's report: per-frame times of both, the speed-up, an encoder's feature cosine."""
    feeds = _feeds(model, images)
    fp32, int8 = _per_frame_ms(model, feeds), _per_frame_ms(twin, feeds)
    entry = {"fp32_ms_per_frame": fp32, "int8_ms_per_frame": int8, "speedup": fp32 / int8}
    if model.spec.role == "encoder":
        a = np.concatenate([model(**f)["feature"] for f in feeds])
        b = np.concatenate([twin(**f)["feature"] for f in feeds])
        cosine = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-30)
        entry["feature_cosine"] = float(np.mean(cosine))
    return entry


def _pose_changes(sequence, shown, models, quantized, progress):
    """What the int8 set changes on the first ``shown`` frames of ``sequence``: the APR's and the RPR's
    poses against fp32's, and the APR's and the EKF's errors where the sequence has poses."""
    from ..evaluation.metrics import rotation_errors, translation_errors
    from ..fusion.sequences import filter_sequence
    from ..localization.pipeline import predict

    report: dict[str, Any] = {}
    stretch = dataclasses.replace(
        sequence,
        timestamps=sequence.timestamps[:shown],
        poses=None if sequence.poses is None else sequence.poses[:shown],
        image_paths=None if sequence.image_paths is None else sequence.image_paths[:shown],
    )
    p32, p8 = (predict(stretch, m, progress=progress) for m in (models, quantized))
    T32, T8 = se3.from_pose_vector(p32.apr_pose), se3.from_pose_vector(p8.apr_pose)
    report["apr_change_m"] = float(np.median(translation_errors(T8, T32)))
    report["apr_change_deg"] = float(np.median(rotation_errors(T8, T32)))
    if p32.rpr_pose is not None and p8.rpr_pose is not None:
        U32, U8 = se3.from_pose_vector(p32.rpr_pose), se3.from_pose_vector(p8.rpr_pose)
        report["rpr_change_m"] = float(np.median(translation_errors(U8, U32)))
        report["rpr_change_deg"] = float(np.median(rotation_errors(U8, U32)))
        step = float(np.median(np.linalg.norm(p32.rpr_pose[:, :3], axis=1)))
        report["rpr_change_of_step"] = report["rpr_change_m"] / step if step > 0 else float("nan")
    if stretch.poses is not None:
        report["apr_median_error_m"] = {
            "fp32": float(np.median(translation_errors(T32, stretch.poses))),
            "int8": float(np.median(translation_errors(T8, stretch.poses))),
        }
        if p32.rpr_pose is not None:
            ekf = [filter_sequence(p, noise="fixed").poses for p in (p32, p8)]
            report["ekf_median_error_m"] = {
                name: float(np.median(translation_errors(poses, stretch.poses)))
                for name, poses in zip(("fp32", "int8"), ekf, strict=True)
            }
    return report
