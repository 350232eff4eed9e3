"""Fold variance factors into exported heads: ``log_var' = log_var + log(s)`` per block.

The exported APR and RPR heads end in one log-variance per block (translation, rotation), each a
linear layer (``head.log_var_translation`` and ``head.log_var_rotation``), so a factor ``s`` on a
block's variance is ``log(s)`` added to that layer's bias, as training folds the scales it fits on
the validation split (``train.calibrate_heads``). The poses are untouched; the result is checked on
random features against the source before it is written.

Run: python -m vkfpos_models.rescale MODELS -o OUT [--apr T R] [--rpr T R]

writes the set at MODELS into the new folder OUT with the named heads' variances times (T, R); every
other file is copied as it is.
"""

import argparse
import shutil
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import numpy_helper

from vkfpos_filter.errors import InputError
from vkfpos_filter.networks.onnx_models import load_model

#: The bias initializers of the two log-variance layers, in block order (translation, rotation).
BIASES = ("head.log_var_translation.bias", "head.log_var_rotation.bias")
#: Largest allowed difference (log units) between the rescaled output and the source's plus log(s).
TOLERANCE = 1e-5


def _factors(factors):
    factors = np.asarray(factors, dtype=np.float64)
    if factors.shape != (2,) or not np.all(np.isfinite(factors)) or np.any(factors <= 0):
        raise InputError(f"variance factors must be two positive numbers (translation, rotation), got {factors}")
    return factors


def rescale_head(source, target, factors):
    """Write the head at ``source`` to ``target`` with its block variances times ``factors`` (T, R)."""
    factors = _factors(factors)
    model = onnx.load(str(source))
    initializers = {init.name: init for init in model.graph.initializer}
    missing = [name for name in BIASES if name not in initializers]
    if missing:
        raise InputError(f"{source}: no {', '.join(missing)}: not a head exported by vkfpos_models")
    for name, factor in zip(BIASES, factors, strict=True):
        bias = numpy_helper.to_array(initializers[name])
        initializers[name].CopyFrom(numpy_helper.from_array((bias + np.log(factor)).astype(bias.dtype), name))
    _check(source, model, np.log(factors))
    with open(target, "wb") as file:
        file.write(model.SerializeToString())


def _check(source, model, shift):
    """The rescaled model's poses equal the source's and its log-variances are the source's plus ``shift``."""
    before = ort.InferenceSession(str(source), providers=["CPUExecutionProvider"])
    after = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    feeds = {}
    for item in before.get_inputs():
        width = item.shape[-1] if isinstance(item.shape[-1], int) else 1
        feeds[item.name] = np.random.default_rng(0).standard_normal((4, width)).astype(np.float32)
    (pose_0, log_var_0), (pose_1, log_var_1) = (s.run(["pose", "log_var"], feeds) for s in (before, after))
    if not np.array_equal(pose_0, pose_1) or np.max(np.abs(log_var_1 - log_var_0 - shift)) > TOLERANCE:
        raise InputError(f"{source}: rescaling changed more than the log-variances' offsets")


def rescale_models(source, target, *, apr=(1.0, 1.0), rpr=(1.0, 1.0)):
    """Copy the model set at ``source`` into the new folder ``target``, its heads' variances times ``apr`` and
    ``rpr`` (translation, rotation factors). The set is written beside ``target`` and renamed to it when
    complete."""
    source, target = Path(source), Path(target)
    factors = {"apr_head": _factors(apr), "rpr_head": _factors(rpr)}
    if target.exists():
        raise InputError(f"{target} exists: the rescaled set goes into a new folder")
    partial = target.with_name(f".{target.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    try:
        for path in sorted(source.iterdir()):
            role = load_model(path).spec.role if path.suffix == ".onnx" else None
            if role in factors and not np.all(factors[role] == 1.0):
                rescale_head(path, partial / path.name, factors[role])
            elif path.is_file():
                shutil.copyfile(path, partial / path.name)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    partial.rename(target)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", help="folder of the model set")
    parser.add_argument("-o", "--out", required=True, help="new folder for the rescaled set")
    parser.add_argument("--apr", nargs=2, type=float, default=(1.0, 1.0), metavar=("T", "R"))
    parser.add_argument("--rpr", nargs=2, type=float, default=(1.0, 1.0), metavar=("T", "R"))
    args = parser.parse_args(argv)
    try:
        rescale_models(args.models, args.out, apr=args.apr, rpr=args.rpr)
    except InputError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")


if __name__ == "__main__":
    main()
