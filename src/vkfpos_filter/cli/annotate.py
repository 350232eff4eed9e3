"""`vkfpos annotate`: write vkfpos metadata into a model exported elsewhere."""


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "annotate",
        help="add vkfpos metadata to an ONNX model exported elsewhere (AtLoc, MapNet, PoseNet)",
        description="Copy MODEL.onnx to OUT.onnx with the vkfpos.* metadata set, reading AtLoc/MapNet stats "
        "files as they are (stats.txt: pixel mean, then pixel variance; pose_stats.txt: translation mean, then "
        "std). The result is checked against the contract.",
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
    parser.set_defaults(run=run)


IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def _log_var_layout(path):
    """The log-variance layout a model's outputs show: "none" without a ``log_var`` output, "axis" for a
    width of 6, "block" otherwise."""
    import onnxruntime as ort

    from ..errors import ModelError

    try:
        outputs = {
            o.name: o.shape for o in ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).get_outputs()
        }
    except Exception as error:  # onnxruntime raises its own exception types
        raise ModelError(f"{path}: not a loadable ONNX model ({error})") from error
    if "log_var" not in outputs:
        return "none"
    return "axis" if len(outputs["log_var"]) == 2 and outputs["log_var"][1] == 6 else "block"


def _triple(text, name):
    from ..errors import InputError

    try:
        values = [float(x) for x in text.split(",")]
    except ValueError as error:
        raise InputError(f"{name} expects three comma-separated numbers, got {text!r}") from error
    if len(values) != 3:
        raise InputError(f"{name} expects three comma-separated numbers, got {text!r}")
    return values


def run(args):
    from ..contract import IMAGE_ROLES, POSE_ROLES, ModelSpec
    from ..datasets.seven_scenes import read_pixel_stats, read_pose_stats
    from ..errors import InputError, ModelError
    from ..onnx_models import OnnxModel, write_metadata
    from ._common import refuse_overwrites

    refuse_overwrites([("MODEL.onnx", args.model)], [("-o", args.output)])
    values = {}
    if args.role in IMAGE_ROLES:
        mean, std = list(IMAGENET_MEAN), list(IMAGENET_STD)
        if args.pixel_stats:
            mean, std = (values.tolist() for values in read_pixel_stats(args.pixel_stats))
        mean = _triple(args.pixel_mean, "--pixel-mean") if args.pixel_mean else mean
        std = _triple(args.pixel_std, "--pixel-std") if args.pixel_std else std
        values.update(resize=args.resize, crop=args.crop, pixel_mean=mean, pixel_std=std)
    if args.role in POSE_ROLES:
        values.update(rotation=args.rotation, log_var=args.log_var or _log_var_layout(args.model))
        if args.pose_stats:
            values["translation_mean"], values["translation_std"] = read_pose_stats(args.pose_stats)
    elif args.pose_stats:
        raise InputError(f"--pose-stats applies to pose models, not to role {args.role!r}")
    metadata = ModelSpec.build(args.role, source="the command line", **values).to_metadata()
    write_metadata(args.model, args.output, metadata)
    print(f"wrote {args.output} with {len(metadata)} vkfpos metadata keys")
    try:
        OnnxModel(args.output, provider="CPUExecutionProvider")
    except ModelError as error:
        print(f"warning: the annotated model does not fit the contract yet: {error}")
        return 1
    return 0
