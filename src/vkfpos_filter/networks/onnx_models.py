"""The ONNX plug-in: sessions that check the contract (:mod:`vkfpos_filter.networks.contract`) and model sets; the
images going in and the outputs coming out are :mod:`vkfpos_filter.networks.preprocessing`'s."""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._files import as_path, atomic_open
from ..errors import InputError, ModelError
from .contract import INPUT_RANKS, IO, PREFIX, ModelSpec, article

if TYPE_CHECKING:
    from .._typing import PathLike

log = logging.getLogger(__name__)

__all__ = [
    "OnnxModel",
    "Models",
    "load_model",
    "load_models",
    "as_models",
    "write_metadata",
    "contract_problems",
    "new_session",
    "models_path",
    "SHIPPED_MODELS",
]


#: The model sets installed with the package, by the short name every entry point takes for them
#: (``load_models("demo")``, ``vkfpos run --models demo``): the demo room's networks.
SHIPPED_MODELS = {"demo": Path(__file__).resolve().parents[1] / "demo_models"}


def models_path(path: PathLike) -> Path:
    """The path of a model file or folder: ``path``, or the shipped set a short name of SHIPPED_MODELS names
    where no file or folder of that name exists here."""
    given = as_path(path, "path")
    if str(path) in SHIPPED_MODELS and not given.exists():
        return SHIPPED_MODELS[str(path)]
    return given


def write_metadata(source: PathLike, target: PathLike, metadata: dict[str, str]) -> None:
    """Copy an ONNX model with ``metadata`` (dict of str) set in its metadata_props (needs the onnx package)."""
    import onnx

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


def new_session(path: PathLike, provider: str | None = None, threads: int | None = None, spinning: bool = False) -> Any:
    """The onnxruntime ``InferenceSession`` an :class:`OnnxModel` runs: every graph optimization, ``threads``
    intra-op threads (all cores by default), spinning threads only where ``spinning`` (recorded frames at
    full throughput; a live source's frames sleep between them), ``provider`` (CUDA where available, then
    CPU, by default). A ModelError where onnxruntime cannot load the file."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = threads or os.cpu_count() or 1
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    options.log_severity_level = 1 if log.isEnabledFor(logging.DEBUG) else 3  # its own warnings only with -vv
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
        self.session = new_session(self.path, provider, threads, spinning)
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
        caller, as :meth:`vkfpos_filter.networks.preprocessing.Decoder.row` makes it)."""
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
    named = article(spec.role)
    for name in IO[spec.role][0]:
        if name not in have_in:
            problems.append(f"{named} model needs input {name!r}; it has {', '.join(have_in) or 'none'}")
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
            problems.append(f"{named} model needs output {name!r}; it has {', '.join(have_out) or 'none'}{hint}")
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
    """Load a model file or a folder of them and check that they form a usable set. ``path`` may also be the
    short name of a set installed with the package (:data:`SHIPPED_MODELS`: ``"demo"``).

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
    :class:`~vkfpos_filter.localization.localizer.Localizer`).

    Raises
    ------
    ModelError
        Naming the file and what does not fit.
    """
    path = models_path(path)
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


def as_models(models: Models | PathLike, **load: object) -> Models:
    """``models`` as a Models: itself, or the set :func:`load_models` loads from a path (with ``load``'s
    keywords); an InputError for anything else."""
    if isinstance(models, Models):
        return models
    if isinstance(models, str | os.PathLike):
        return load_models(models, **load)  # type: ignore[arg-type]
    raise InputError(f"`models` must be a Models (vkfpos_filter.load_models) or a path to them, got "
                     f"{type(models).__name__}")  # fmt: skip
