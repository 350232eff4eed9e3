"""The ONNX plug-in: sessions that check the contract (:mod:`vkfpos_filter.contract`), model sets, OpenCV
preprocessing and the decoding of the networks' outputs."""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .contract import INPUT_RANKS, IO, MAX_SIDE, PREFIX, ROLES, ModelSpec, _article
from .errors import ModelError

if TYPE_CHECKING:
    from ._typing import ArrayLike, FloatArray, PathLike

log = logging.getLogger(__name__)

__all__ = [
    "ModelSpec",
    "OnnxModel",
    "Models",
    "load_model",
    "load_models",
    "preprocess",
    "decode_outputs",
    "Decoder",
    "write_metadata",
    "contract_problems",
    "same_preprocessing",
    "ROLES",
]


def write_metadata(source: PathLike, target: PathLike, metadata: dict[str, str]) -> None:
    """Copy an ONNX model with ``metadata`` (dict of str) set in its metadata_props (needs the onnx package)."""
    import onnx

    from ._files import atomic_open

    try:
        model = onnx.load(str(source))
    except Exception as error:  # onnx raises several types for corrupt files
        raise ModelError(f"{source}: not a readable ONNX model ({error})") from error
    existing = {p.key: p for p in model.metadata_props}
    for key, value in metadata.items():
        if key in existing:
            existing[key].value = str(value)
        else:
            entry = model.metadata_props.add()
            entry.key, entry.value = key, str(value)
    with atomic_open(target, "wb") as file:
        file.write(model.SerializeToString())


def _session(path, provider=None, threads=None, spinning=False):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = threads or os.cpu_count() or 1
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    available = ort.get_available_providers()
    if provider is None:
        providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
    elif provider not in available:
        hint = (
            " (the GPU build: pip install 'vkfpos_filter[gpu]' in place of onnxruntime)" if "CUDA" in provider else ""
        )
        raise ModelError(f"execution provider {provider!r} is not available; available: {', '.join(available)}{hint}")
    else:
        providers = [provider] + (["CPUExecutionProvider"] if provider != "CPUExecutionProvider" else [])
    try:
        return ort.InferenceSession(str(path), options, providers=providers)
    except Exception as error:  # onnxruntime raises its own exception types
        raise ModelError(f"{path}: not a loadable ONNX model ({error})") from error


def _finite_sum(out):
    """Whether the sum of an output is finite (then every value is): one call, a Python sum over a few values
    (a numpy reduction costs more than their sum)."""
    return math.isfinite(sum(out.ravel().tolist()) if out.size <= 64 else out.sum())


class OnnxModel:
    """One ONNX model of the contract: a session, its spec, and checked inputs and outputs."""

    def __init__(
        self, path: PathLike, *, provider: str | None = None, threads: int | None = None, spinning: bool = False
    ) -> None:
        self.path = Path(path)
        self.session = _session(self.path, provider, threads, spinning)
        try:
            metadata = dict(self.session.get_modelmeta().custom_metadata_map)
            self.spec = ModelSpec.from_metadata(metadata, self.path)
            self.outputs = self.spec.outputs  # the names, in order (computed once: read on every call)
            self._check_io()
        except UnicodeDecodeError as error:  # a corrupt file's metadata or tensor names
            raise ModelError(
                f"{self.path}: its metadata or tensor names are not UTF-8 text ({error.reason})"
            ) from error

    def _check_io(self):
        problems = contract_problems(self.spec, self.session.get_inputs(), self.session.get_outputs())
        if problems:
            raise ModelError(f"{self.path}: " + "; ".join(problems))
        batches = {i.shape[0] for i in self.session.get_inputs() if isinstance(i.shape[0], int)}
        self.static_batch = batches.pop() if batches else None
        self._output_names = list(self.outputs)
        widths = {"pose": 6, "log_var": 2 if self.spec.log_var == "block" else 6}
        self._expected = [(name, widths.get(name, 0)) for name in self.outputs]  # 0: any width

    def _run(self, inputs):
        try:
            return self.session.run(self._output_names, inputs)
        except Exception as error:  # onnxruntime raises its own exception types
            shapes = ", ".join(f"{k} {tuple(v.shape)}" for k, v in inputs.items())
            raise ModelError(f"{self.path}: inference failed on {shapes} ({error})") from error

    def __call__(self, **inputs):
        """The outputs (dict name -> (N, K) array) of N rows of inputs, in chunks of the model's static
        batch size where it has one (the last chunk padded by repeating its last row)."""
        inputs = {k: np.ascontiguousarray(v, np.float32) for k, v in inputs.items()}
        n = len(next(iter(inputs.values())))
        chunk = self.static_batch or n
        if chunk == n:  # one call: no chunks to join
            return dict(zip(self.outputs, self.run_checked(inputs, n), strict=True))
        parts = []
        for start in range(0, n, chunk):
            rows = {k: v[start : start + chunk] for k, v in inputs.items()}
            short = chunk - len(next(iter(rows.values())))
            if short:
                rows = {k: np.concatenate([v, np.repeat(v[-1:], short, axis=0)]) for k, v in rows.items()}
            parts.append([out[: chunk - short] for out in self.run_checked(rows, chunk)])
        outputs = [np.concatenate(column) for column in zip(*parts, strict=True)]
        return dict(zip(self.outputs, outputs, strict=True))

    def run_checked(self, inputs: dict[str, np.ndarray], n: int = 1, *, finite: bool = True) -> list[np.ndarray]:
        """One session call on n rows of float32 C-contiguous inputs (no chunks): the outputs in contract
        order, checked (the path of a frame-by-frame loop; ``finite=False`` leaves the finite check to the
        caller, as :meth:`Decoder.row` makes it)."""
        return self._checked(self._run(inputs), n, finite)

    def _checked(self, outputs, n, finite=True):
        """The outputs, each of which must have the shape (n, K) the contract gives (K = 6 for 'pose', 2 or
        6 for 'log_var' as the metadata says) and be finite."""
        for (name, width), out in zip(self._expected, outputs, strict=True):
            shape = out.shape
            if len(shape) != 2 or shape[0] != n or (width and shape[1] != width):
                raise self._shape_error(name, width, shape, n)
            if finite and not _finite_sum(out) and not np.isfinite(out).all():
                bad = ~np.isfinite(out).all(axis=1)
                raise ModelError(
                    f"{self.path}: output {name!r} is NaN or inf on input row {int(np.flatnonzero(bad)[0])}"
                )
        return outputs

    def _shape_error(self, name, width, shape, n):
        if len(shape) != 2 or shape[0] != n:
            return ModelError(f"{self.path}: output {name!r} has shape {shape} for {n} inputs, expected ({n}, K)")
        expected = "6" if name == "pose" else f"{width} (metadata {PREFIX}log_var={self.spec.log_var})"
        return ModelError(f"{self.path}: output {name!r} has {shape[1]} columns, expected {expected}")


def contract_problems(spec: ModelSpec, inputs: list, outputs: list) -> list[str]:
    """Everything about a model's inputs and outputs (onnxruntime NodeArg lists: name, shape) that does not
    fit the contract for ``spec``: a list of sentences, empty when it fits."""
    problems = []
    have_in, have_out = {i.name: i.shape for i in inputs}, {o.name: o.shape for o in outputs}
    article = _article(spec.role)
    for name in IO[spec.role][0]:
        if name not in have_in:
            problems.append(f"{article} model needs input {name!r}; it has {', '.join(have_in) or 'none'}")
            continue
        shape = have_in[name]
        if len(shape) != INPUT_RANKS[name]:
            problems.append(f"input {name!r} has rank {len(shape)} ({shape}), expected {INPUT_RANKS[name]}")
        elif name.startswith("image"):
            problems += _image_size_problems(spec, name, shape)
    batches = {shape[0] for shape in have_in.values() if shape and isinstance(shape[0], int)}
    if len(batches) > 1:
        problems.append(f"its inputs have different static batch sizes {sorted(batches)}")
    for name in spec.outputs:
        if name not in have_out:
            hint = ""
            if name == "log_var":
                hint = f" (a pose-only network declares {PREFIX}log_var=none: vkfpos annotate --log-var none)"
            problems.append(f"{article} model needs output {name!r}; it has {', '.join(have_out) or 'none'}{hint}")
        elif len(have_out[name]) != 2:
            problems.append(f"output {name!r} must have rank 2 [N, K], got {have_out[name]}")
        elif name == "pose" and isinstance(have_out[name][1], int) and have_out[name][1] != 6:
            problems.append(f"output 'pose' must be [N, 6], got {have_out[name]}")
        elif name == "log_var":
            width, expected = have_out[name][1], 2 if spec.log_var == "block" else 6
            if isinstance(width, int) and width != expected:
                problems.append(
                    f"output 'log_var' is [N, {width}] but metadata {PREFIX}log_var={spec.log_var} means "
                    f"[N, {expected}]"
                )
    return problems


def _image_size_problems(spec, name, shape):
    """A static H x W of an image input must be the size the preprocessing gives every image."""
    static = tuple(d for d in shape[2:] if isinstance(d, int))
    if len(static) != 2:
        return []
    size = spec.input_size
    if size is None:
        return [
            f"input {name!r} is static {static[0]}x{static[1]} but resize shorter_side={spec.resize[1]} without a "
            f"crop gives sizes that depend on the images; declare crop center={static[0]}x{static[1]} or resize "
            f"exact={static[0]}x{static[1]}"
        ]
    if tuple(size) != static:
        return [
            f"input {name!r} is static {static[0]}x{static[1]} but the preprocessing gives {size[0]}x{size[1]}; "
            f"declare resize exact={static[0]}x{static[1]} (or a crop of that size)"
        ]
    return []


def load_model(
    path: PathLike, *, provider: str | None = None, threads: int | None = None, spinning: bool = False
) -> OnnxModel:
    """Load and check one ONNX model of the contract (``provider``, ``threads``, ``spinning``: as
    :func:`load_models`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    return OnnxModel(path, provider=provider, threads=threads, spinning=spinning)


@dataclass
class Models:
    """A complete set: shared-encoder (encoder, apr_head, rpr_head) or full (apr, rpr) models."""

    encoder: OnnxModel | None = None
    apr_head: OnnxModel | None = None
    rpr_head: OnnxModel | None = None
    apr: OnnxModel | None = None
    rpr: OnnxModel | None = None

    @property
    def shared(self):
        return self.encoder is not None

    @property
    def image_spec(self):
        """The preprocessing spec (of the encoder, or of the APR model)."""
        return (self.encoder or self.apr).spec

    @property
    def has_rpr(self):
        return (self.rpr_head if self.shared else self.rpr) is not None

    @property
    def apr_spec(self):
        """The spec of the model whose outputs are the absolute poses."""
        return (self.apr_head or self.apr).spec

    @property
    def rpr_spec(self):
        """The spec of the model whose outputs are the relative poses."""
        return (self.rpr_head or self.rpr).spec

    def _model(self, role: str) -> OnnxModel:
        model = getattr(self, role)
        if model is None:
            raise ModelError(f"this model set has no {role} model")
        return model

    def encode(self, images: np.ndarray) -> np.ndarray:
        """What the APR and the RPR take of each frame: the encoder's features (N, D) of preprocessed
        images (N, 3, H, W), or the images themselves for full models."""
        return self._model("encoder")(image=images)["feature"] if self.shared else images

    def absolute(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Raw APR outputs (pose (N, 6), log_var (N, 2 | 6) or None for a pose-only APR) of the frames'
        codes (see :meth:`encode`)."""
        out = self._model("apr_head")(feature=codes) if self.shared else self._model("apr")(image=codes)
        return out["pose"], out.get("log_var")

    def relative(self, codes_prev: np.ndarray, codes_curr: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Raw RPR outputs (pose (N, 6), log_var (N, 2 | 6) or None for a pose-only RPR) of frame pairs'
        codes (see :meth:`encode`)."""
        if self.shared:
            out = self._model("rpr_head")(feature_prev=codes_prev, feature_curr=codes_curr)
        else:
            out = self._model("rpr")(image_prev=codes_prev, image_curr=codes_curr)
        return out["pose"], out.get("log_var")


def load_models(
    path: PathLike, *, provider: str | None = None, threads: int | None = None, spinning: bool = False
) -> Models:
    """Load a model file or a folder of them and check that they form a usable set.

    A folder must hold either ``encoder`` and ``apr_head`` models (and an
    ``rpr_head`` for filtering) or an ``apr`` model (and an ``rpr``), recognized
    by their ``vkfpos.role`` metadata, not by file name.

    ``provider``: the onnxruntime execution provider (default: CUDA where the
    installed build has it, else CPU). ``threads``: onnxruntime's intra-op
    threads (default: one a core). ``spinning``: idle worker threads spin
    rather than sleep, between operators and between calls. That is faster for
    work over recorded frames (``predict`` on the demo models 16 %, a ResNet34
    int8 encoder 25 %: ``benchmarks/RESULTS.md``) and slower for a live loop
    whose other threads need the cores (the default, False, is for
    :class:`~vkfpos_filter.localizer.Localizer`).

    Raises
    ------
    ModelError
        Naming the file and what does not fit.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.onnx"))
        if not files:
            raise ModelError(f"{path}: no .onnx files in this folder")
    elif path.is_file():
        files = [path]
    else:
        raise FileNotFoundError(f"{path}: no such model file or folder")
    models = Models()
    for file in files:
        model = OnnxModel(file, provider=provider, threads=threads, spinning=spinning)
        previous = getattr(models, model.spec.role)
        if previous is not None:
            raise ModelError(f"{path}: two models claim role {model.spec.role!r}: {previous.path.name} and {file.name}")
        setattr(models, model.spec.role, model)
    if models.encoder is not None or models.apr_head is not None or models.rpr_head is not None:
        if models.encoder is None or models.apr_head is None:
            raise ModelError(f"{path}: a shared-encoder set needs an encoder and an apr_head model")
        if models.apr is not None or models.rpr is not None:
            raise ModelError(f"{path}: mixes shared-encoder and full models; keep one form per folder")
    elif models.apr is None:
        raise ModelError(f"{path}: no APR model: expected an apr model or an encoder with an apr_head")
    return models


def same_preprocessing(a: ModelSpec, b: ModelSpec) -> bool:
    """Whether two image models' specs preprocess alike (resize, crop, pixel mean and std)."""
    keys = ("vkfpos.resize", "vkfpos.crop", "vkfpos.pixel_mean", "vkfpos.pixel_std")
    ma, mb = a.to_metadata(), b.to_metadata()
    return all(ma[k] == mb[k] for k in keys)


def _resize_shape(height, width, resize):
    kind, value = resize
    if kind == "exact":
        return value
    scale = value / min(height, width)
    size = max(1, round(height * scale)), max(1, round(width * scale))
    if max(size) > MAX_SIDE:
        raise ModelError(
            f"resizing a {height}x{width} image to shorter side {value} gives {size[0]}x{size[1]}, "
            f"beyond {MAX_SIDE} pixels a side"
        )
    return size


def preprocess(image: np.ndarray, spec: ModelSpec) -> np.ndarray:
    """One RGB uint8 image (H, W, 3) to the network input (3, h, w) float32, as ``spec`` says.

    Resize (INTER_AREA when shrinking, INTER_LINEAR when enlarging), centre crop,
    scale to [0, 1], normalize by the pixel mean and std, HWC -> CHW.
    """
    height, width = image.shape[:2]
    new_h, new_w = _resize_shape(height, width, spec.resize)
    if (new_h, new_w) != (height, width):
        shrinking = new_h * new_w < height * width
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    if spec.crop is not None:
        crop_h, crop_w = spec.crop
        if crop_h > image.shape[0] or crop_w > image.shape[1]:
            raise ModelError(
                f"crop {crop_h}x{crop_w} is larger than the resized image {image.shape[0]}x{image.shape[1]}"
            )
        top, left = (image.shape[0] - crop_h) // 2, (image.shape[1] - crop_w) // 2
        image = image[top : top + crop_h, left : left + crop_w]
    mean: np.ndarray = np.asarray(spec.pixel_mean, dtype=np.float32)  # an image model's: set
    std: np.ndarray = np.asarray(spec.pixel_std, dtype=np.float32)
    x = (image.astype(np.float32) / 255.0 - mean) / std
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def decode_outputs(pose: ArrayLike, log_var: ArrayLike | None, spec: ModelSpec) -> tuple[FloatArray, FloatArray | None]:
    """Network outputs to pose vectors (t [m], phi [rad]) and the log-variances of that vector.

    Undoes the translation normalization (t = mean + std * t_net, variances times std^2, so a block
    log-variance becomes per-axis when std differs between axes) and converts ``logq`` (u, with
    q = (cos|u|, sin|u| u/|u|)) to the rotation vector phi = 2 u (variances times 4). Log-variances outside
    the accepted range (:data:`vkfpos_filter.predictions.LOG_VAR_RANGE`) are clipped into it, with one
    warning per role.

    Returns
    -------
    pose : ndarray of shape (N, 6)
    log_var : ndarray of shape (N, 2) or (N, 6), or None (a pose-only model's, given as None)
    """
    return Decoder(spec)(pose, log_var)


_clipped_roles: set[str] = set()


class Decoder:
    """:func:`decode_outputs` for one spec, its constants computed once (for loops over single frames).

    pose = scale * pose_net + offset and log_var = log_var_net + shift (made per axis first where the
    translation std differs between axes), then clipped into range.
    """

    def __init__(self, spec: ModelSpec) -> None:
        from .predictions import log_var_bounds

        self.role = spec.role
        mean, std = np.asarray(spec.translation_mean, float), np.asarray(spec.translation_std, float)  # set
        rotation = 2.0 if spec.rotation == "logq" else 1.0  # phi = 2 u
        self.scale = np.concatenate([std, np.full(3, rotation)])
        self.offset = np.concatenate([mean, np.zeros(3)])
        shift = np.concatenate([2.0 * np.log(std), np.full(3, 2.0 * np.log(rotation))])
        self.anisotropic = not np.all(np.abs(std - std[0]) <= 1e-8 + 1e-5 * abs(std[0]))  # as np.allclose
        self.shifts = {6: shift, 2: shift[[0, 3]]}  # per axis, per block
        self.bounds = {6: log_var_bounds(6), 2: log_var_bounds(2)}

    def __call__(self, pose: ArrayLike, log_var: ArrayLike | None) -> tuple[FloatArray, FloatArray | None]:
        vector: FloatArray = self.scale * np.asarray(pose) + self.offset  # float64
        if log_var is None:
            return vector, None
        raw = np.asarray(log_var)
        if raw.shape[1] == 2 and self.anisotropic:
            raw = np.repeat(raw, 3, axis=1)
        if raw.shape[1] not in self.shifts:
            raise ModelError(f"the {self.role}'s log_var has {raw.shape[1]} columns, expected 2 or 6")
        shifted: FloatArray = raw + self.shifts[raw.shape[1]]
        low, high = self.bounds[raw.shape[1]]
        outside = (shifted < low) | (shifted > high)
        if not outside.any():
            return vector, shifted
        self._warn_clipped(int(outside.sum()), outside.size)
        return vector, np.clip(shifted, low, high)

    def row(self, pose: np.ndarray, log_var: np.ndarray | None, source: object) -> tuple[FloatArray, FloatArray | None]:
        """``self`` on one row of outputs, pose (6,) and log_var (w,) or None, compiled (a frame-by-frame loop's
        path): pose (6,) and log_var (2 | 6,). A value that is not finite is a ModelError naming ``source``."""
        if log_var is None:
            vector, _ = self(pose[None], None)
            if not np.isfinite(vector).all():
                raise ModelError(f"{source}: output 'pose' is NaN or inf")
            return vector[0], None
        from ._kernels.decoding import decode_row_into

        width = 6 if len(log_var) == 6 or self.anisotropic else 2
        vector, decoded = np.empty(6), np.empty(width)
        low, high = self.bounds[width]
        clipped = decode_row_into(pose, log_var, self.scale, self.offset, self.shifts[width], low, high, vector,
                                  decoded)  # fmt: skip
        if clipped < 0:
            name = "pose" if not np.isfinite(pose).all() else "log_var"
            raise ModelError(f"{source}: output {name!r} is NaN or inf")
        if clipped:
            self._warn_clipped(clipped, width)
        return vector, decoded

    def _warn_clipped(self, count, size):
        if self.role not in _clipped_roles:
            _clipped_roles.add(self.role)
            log.warning(
                "the %s's log-variances leave the accepted range (%d of %d values here): clipped to it; "
                "later clips are not reported", self.role, count, size,
            )  # fmt: skip
