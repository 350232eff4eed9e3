"""`vkfpos annotate`: write vkfpos metadata into a model exported elsewhere."""

from .._files import check_outputs
from ..errors import InputError, ModelError
from ..networks.onnx_graph import graph_io, map_names, random_nodes, rename_tensors


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "annotate",
        help="add vkfpos metadata to an ONNX model exported elsewhere (AtLoc, MapNet, PoseNet)",
        description="Copy MODEL.onnx to OUT.onnx with the vkfpos.* metadata set, reading AtLoc/MapNet stats "
        "files as they are (stats.txt: pixel mean, then pixel variance; pose_stats.txt: translation mean, then "
        "std), and the inputs and outputs renamed to the contract's (a plain export's `input.1` or `x` becomes "
        "`image`, its (N, 6) output `pose`). The result is checked first: a model that would not fit is not "
        "written, and every problem is listed.",
    )
    parser.add_argument("model", metavar="MODEL.onnx", help="the exported model")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.onnx", help="annotated copy to write")
    parser.add_argument("--role", required=True, choices=("apr", "rpr", "encoder", "apr_head", "rpr_head"))
    parser.add_argument(
        "--rotation", choices=("rotvec", "logq"), default="rotvec", help="rotation output (default rotvec)"
    )
    parser.add_argument(
        "--log-var",
        choices=("block", "axis", "none"),
        help="log-variance layout: block [N, 2], axis [N, 6], none (a pose-only network: the filter learns its "
        "noise); default: read from the model's outputs",
    )
    parser.add_argument(
        "--resize", default="shorter_side=256", help="shorter_side=N or exact=HxW (default shorter_side=256)"
    )
    parser.add_argument("--crop", default="none", help="none or center=HxW (default none)")
    parser.add_argument("--pixel-stats", metavar="stats.txt", help="pixel mean (row 1) and variance (row 2)")
    parser.add_argument("--pixel-mean", metavar="R,G,B", help="pixel mean in [0, 1] (default ImageNet's)")
    parser.add_argument("--pixel-std", metavar="R,G,B", help="pixel std in [0, 1] (default ImageNet's)")
    parser.add_argument("--pose-stats", metavar="pose_stats.txt", help="translation mean (row 1) and std (row 2)")
    parser.add_argument(
        "--inputs",
        metavar="A[,B]",
        help="the model's input(s) that are the contract's, in its order (default: by count)",
    )
    parser.add_argument(
        "--outputs",
        metavar="POSE[,LOG_VAR]",
        help="the model's output(s) that are the pose and the log-variance (default: by count and width)",
    )
    parser.set_defaults(run=run)


IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def _log_var_layout(outputs, given):
    """The log-variance layout the outputs show: "none" with one output, else the width (2: block, 6: axis)
    of the one that is not the pose (``given``: the --outputs names)."""
    shapes = dict(outputs)
    if len(outputs) == 1:
        return "none"
    if given is not None and len(given) == 2 and given[1] in shapes:
        width = (shapes[given[1]] or [None])[-1]
    elif "log_var" in shapes:
        width = (shapes["log_var"] or [None])[-1]
    else:
        widths = [(shape or [None])[-1] for _, shape in outputs]
        width = 2 if 2 in widths else 6
    return "axis" if width == 6 else "block"


def _triple(text, name):
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError as error:
        raise InputError(f"{name} expects three comma-separated numbers, got {text!r}") from error
    if len(values) != 3:
        raise InputError(f"{name} expects three comma-separated numbers, got {text!r}")
    return values


def run(args):
    import onnx
    import onnxruntime as ort

    from .._files import atomic_open
    from ..networks.contract import IO
    from ..networks.onnx_models import contract_problems

    check_outputs([("MODEL.onnx", args.model)], [("-o", args.output)])
    try:
        model = onnx.load(args.model)
    except FileNotFoundError:
        raise
    except Exception as error:  # onnx raises several types for corrupt files
        raise ModelError(f"{args.model}: not a readable ONNX model ({error})") from error
    inputs, outputs = graph_io(model)
    given_inputs = args.inputs.split(",") if args.inputs else None
    given_outputs = args.outputs.split(",") if args.outputs else None
    spec = _spec(args, outputs, given_outputs)
    renamed_inputs, problems = map_names(inputs, IO[args.role][0], given_inputs, "input")
    renamed_outputs, output_problems = map_names(outputs, spec.outputs, given_outputs, "output")
    problems += output_problems
    renames = {**renamed_inputs, **renamed_outputs}
    if not problems:
        try:
            rename_tensors(model, renames)
        except ModelError as error:
            problems.append(str(error))
    for key, value in spec.to_metadata().items():
        entry = next((p for p in model.metadata_props if p.key == key), None) or model.metadata_props.add()
        entry.key, entry.value = key, value
    data = model.SerializeToString()
    if not problems:
        try:
            session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
            problems += contract_problems(spec, session.get_inputs(), session.get_outputs())
        except Exception as error:  # onnxruntime raises its own exception types
            problems.append(f"onnxruntime cannot load the result ({error})")
    problems += random_nodes(model)
    if problems:
        raise ModelError(f"{args.model}: {args.output} not written: " + "; ".join(problems))
    with atomic_open(args.output, "wb") as file:
        file.write(data)
    for old, new in renames.items():
        print(f"renamed {old} -> {new}")
    print(f"wrote {args.output} with {len(spec.to_metadata())} vkfpos metadata keys")
    return 0


def _spec(args, outputs, given_outputs):
    """The ModelSpec the flags state for this role (pixel and pose statistics read where given)."""
    from ..datasets.seven_scenes import read_pixel_stats, read_pose_stats
    from ..networks.contract import IMAGE_ROLES, POSE_ROLES, ModelSpec

    values = {}
    if args.role in IMAGE_ROLES:
        mean, std = list(IMAGENET_MEAN), list(IMAGENET_STD)
        if args.pixel_stats:
            mean, std = (values.tolist() for values in read_pixel_stats(args.pixel_stats))
        mean = _triple(args.pixel_mean, "--pixel-mean") if args.pixel_mean else mean
        std = _triple(args.pixel_std, "--pixel-std") if args.pixel_std else std
        values.update(resize=args.resize, crop=args.crop, pixel_mean=mean, pixel_std=std)
    if args.role in POSE_ROLES:
        values.update(rotation=args.rotation, log_var=args.log_var or _log_var_layout(outputs, given_outputs))
        if args.pose_stats:
            values["translation_mean"], values["translation_std"] = read_pose_stats(args.pose_stats)
    elif args.pose_stats:
        raise InputError(f"--pose-stats applies to pose models, not to role {args.role!r}")
    return ModelSpec.build(args.role, source="the command line", **values)
