"""`vkfpos inspect`: what an ONNX model (or a folder of them) declares, and what does not fit."""

from pathlib import Path

from ..errors import ModelError
from ..networks.onnx_graph import random_nodes
from ._common import models_argument


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "inspect",
        help="show the roles, inputs, outputs and metadata of ONNX models",
        description="Print each model's role, inputs, outputs and vkfpos metadata, and every problem with the "
        "contract (all of them at once), including nodes that make the outputs random (a Dropout left in training "
        "mode).",
    )
    parser.add_argument("path", type=models_argument, metavar="MODEL.onnx|DIR|demo",
                        help="a model file or a folder of models, or 'demo' for the shipped ones")  # fmt: skip
    parser.set_defaults(run=run)


def run(args):
    import onnx
    import onnxruntime as ort

    from ..networks.contract import ModelSpec
    from ..networks.onnx_models import contract_problems, load_models

    path = Path(args.path)
    files = sorted(path.glob("*.onnx")) if path.is_dir() else [path]
    if not files or not all(f.is_file() for f in files):
        raise FileNotFoundError(f"{path}: no ONNX model files")
    problems = 0
    for file in files:
        print(f"== {file}")
        try:
            session = ort.InferenceSession(str(file), providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own exception types
            print(f"  problem: not a loadable ONNX model ({error})")
            problems += 1
            continue
        for kind, values in (("input", session.get_inputs()), ("output", session.get_outputs())):
            for value in values:
                print(f"  {kind:6s} {value.name}: {value.type} {value.shape}")
        for key, value in sorted(session.get_modelmeta().custom_metadata_map.items()):
            print(f"  meta   {key} = {value}")
        found = []
        try:
            spec = ModelSpec.from_metadata(dict(session.get_modelmeta().custom_metadata_map), file)
            found += contract_problems(spec, session.get_inputs(), session.get_outputs())
        except ModelError as error:
            found.append(str(error))
        found += random_nodes(onnx.load(str(file)))
        for problem in found:
            print(f"  problem: {problem}")
        if not found:
            print("  ok: fits the vkfpos contract")
        problems += len(found)
    if path.is_dir() and not problems:
        try:
            models = load_models(path, provider="CPUExecutionProvider")
            form = "shared-encoder" if models.shared else "full"
            rpr = "with" if models.has_rpr else "without"
            print(f"set: {form} models {rpr} an RPR")
        except ModelError as error:
            print(f"set problem: {error}")
            problems += 1
    return 1 if problems else 0
