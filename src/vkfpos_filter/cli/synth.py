"""`vkfpos synth`: render synthetic sequences in the 7-Scenes layout."""

from ..errors import InputError

#: Image size (width, height) of `synth` without --size, outside the demo room.
DEFAULT_SIZE = (160, 120)


def _size(text):
    import argparse

    try:
        width, height = (int(x) for x in text.lower().split("x"))
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected WxH such as 160x120, got {text!r}") from error
    return width, height


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "synth",
        help="render a synthetic room dataset (7-Scenes layout)",
        description="Render handheld-like sequences through a procedurally textured room into OUT_DIR in the "
        "7-Scenes layout: seq-XX/frame-XXXXXX.color.png (the image), .depth.png (its z-depth, 16-bit "
        "millimetres) and .pose.txt (the camera-to-world pose), TrainSplit.txt and TestSplit.txt, pose_stats.txt "
        "(the poses' mean and spread) and scene.json (the scene, the size and the intrinsics). The same seed "
        "gives the same bytes.",
    )
    parser.add_argument("out_dir", metavar="OUT_DIR", help="folder to write")
    parser.add_argument("--frames", type=int, default=300, metavar="N", help="frames per sequence (default 300)")
    parser.add_argument("--sequences", type=int, default=4, metavar="K", help="number of sequences (default 4)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    parser.add_argument(
        "--size", type=_size, metavar="WxH",
        help=f"image size (default: with --scene demo the demo models' size, else {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})",
    )  # fmt: skip
    parser.add_argument(
        "--scene",
        default="seed",
        metavar="SCENE",
        help="'seed' (default: the scene follows --seed), 'demo' (the demo models' scene; --seed then picks "
        "only the trajectories) or an integer scene seed",
    )
    parser.add_argument(
        "--textures", choices=("nearest", "bilinear"),
        help="how a pixel samples the textures: the nearest texel or the four around it, bilinearly (default: "
        "with --scene demo the demo models', else nearest)",
    )  # fmt: skip
    parser.add_argument(
        "--lighting", type=float, default=0.0, metavar="A", help="lighting change amplitude in [0, 1) (default 0)"
    )
    parser.add_argument(
        "--motion-blur", type=int, default=0, metavar="K", help="sub-frames averaged for blur (default 0: none)"
    )
    parser.add_argument(
        "--noise", type=float, default=0.0, metavar="SIGMA", help="pixel noise std in [0, 1] units (default 0)"
    )
    parser.add_argument(
        "--depth-noise", type=float, default=0.0, metavar="C",
        help="Kinect-like depth: noise sigma_z = C z^2 (m; a Kinect's C is 1.4e-3), millimetres, holes at grazing "
        "angles and depth edges (default 0: the exact depth)",
    )  # fmt: skip
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an earlier synthetic dataset in OUT_DIR (nothing else)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args):
    from ..datasets.synthetic import Augmentation, Scene, write_dataset
    from ..localization.trained_on import trained_size, trained_textures
    from ..networks.onnx_models import SHIPPED_MODELS

    demo = SHIPPED_MODELS["demo"] if args.scene == "demo" else None  # the demo room as its models know it
    size = args.size or (trained_size(demo) if demo else None) or DEFAULT_SIZE  # `synth --scene demo`, `run`
    textures = args.textures or (trained_textures(demo) if demo else None) or "nearest"

    if args.scene == "seed":
        scene = Scene(args.seed, textures=textures)
    elif args.scene == "demo":
        scene = Scene.demo(textures)
    else:
        try:
            scene = Scene(int(args.scene), textures=textures)
        except ValueError as error:
            raise InputError(f"--scene must be 'seed', 'demo' or an integer, got {args.scene!r}") from error
    augmentation = Augmentation(lighting=args.lighting, motion_blur=args.motion_blur, noise=args.noise)
    out = write_dataset(
        args.out_dir,
        frames=args.frames,
        sequences=args.sequences,
        seed=args.seed,
        size=size,
        scene=scene,
        augmentation=augmentation,
        overwrite=args.overwrite,
        depth_noise=args.depth_noise,
        progress=not args.quiet,
    )
    kind = "sequence" if args.sequences == 1 else "sequences"
    print(f"wrote {args.sequences} {kind} of {args.frames} frames ({size[0]}x{size[1]}) to {out}")
    return 0
