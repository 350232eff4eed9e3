"""Train the VKFPos networks and export them to ONNX.

    python -m vkfpos_models.train --data PATH --out DIR [options]

PATH is anything ``vkfpos_filter.datasets.open_dataset`` reads. Defaults follow
the paper: batch 64, Adam lr 5e-5, weight decay 5e-4, dropout 0.5, shorter side
256, no random crop; ``--color-jitter`` adds ColorJitter(0.7, 0.7, 0.7, 0.5) for
outdoor data. The encoder is shared: each step sums the APR loss of both frames
of a pair and the RPR loss of the pair (pairs i, i + s with s in 1..max_skip).
Translation statistics of the training split normalize the targets and go into
the ONNX metadata. Checkpoints (``checkpoint.pt``) are written every epoch and
``--resume`` continues from one; they are read with ``weights_only=True``.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.evaluation.metrics import rotation_errors, translation_errors
from vkfpos_filter.networks.preprocessing import preprocess
from vkfpos_filter.workflows.calibration import CHI2_MEDIAN

from . import networks
from .data import PairDataset, RenderedPairs, SyntheticPairs, image_spec, translation_stats
from .export import export_models
from .losses import inverse_depth_loss, pose_nll

IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def parse_resize(text):
    kind, _, value = text.partition("=")
    if kind == "shorter_side":
        return ("shorter_side", int(value))
    if kind == "exact":
        h, w = (int(x) for x in value.lower().split("x"))
        return ("exact", (h, w))
    raise argparse.ArgumentTypeError(f"expected shorter_side=N or exact=HxW, got {text!r}")


def resize_text(resize):
    kind, value = resize
    return f"shorter_side={value}" if kind == "shorter_side" else f"exact={value[0]}x{value[1]}"


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m vkfpos_models.train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="dataset path (anything open_dataset reads)")
    parser.add_argument("--out", required=True, help="output folder: checkpoint, ONNX models, training log")
    parser.add_argument("--backbone", choices=networks.BACKBONES, default="resnet34")
    parser.add_argument("--pretrained", help="torchvision ImageNet checkpoint for the ResNet backbone")
    parser.add_argument("--feature-dim", type=int, default=2048, help="feature size (default 2048, as AtLoc)")
    parser.add_argument(
        "--pooling", choices=networks.POOLINGS, default="average", help="global pooling (default average)"
    )
    parser.add_argument(
        "--motion",
        nargs="?",
        const="thumbnail",
        default="none",
        choices=networks.MOTION_LAYERS,
        help="what the RPR head compares between the two frames: 'thumbnail' (the bare flag) Lucas-Kanade on "
        "grey thumbnails (networks.LucasKanadeFlow), 'direct' photometric alignment with a learned inverse "
        "depth (direct_motion.PhotometricMotion; trained with --synthetic-scene)",
    )
    parser.add_argument(
        "--depth-weight",
        type=float,
        default=1.0,
        metavar="W",
        help="weight of the inverse-depth loss of the direct motion layer (mean |log error| over 8x8-pixel "
        "cells; default 1)",
    )
    parser.add_argument(
        "--bank-pairs",
        type=int,
        metavar="N",
        help="with --render-once: pairs rendered in all, of which each epoch takes the next --synthetic-pairs "
        "(default: --synthetic-pairs)",
    )
    parser.add_argument(
        "--val-every", type=int, default=1, metavar="K", help="validate every K epochs and after the last (default 1)"
    )
    parser.add_argument(
        "--render-once",
        action="store_true",
        help="with --synthetic-scene: render the --synthetic-pairs pairs once and reuse them every epoch under "
        "a new light and noise (the direct motion layer always does)",
    )
    parser.add_argument(
        "--no-calibrate",
        action="store_true",
        help="do not fold variance scales fitted on the validation split into the exported heads",
    )
    parser.add_argument(
        "--rpr-calibration-horizon",
        type=int,
        default=1,
        metavar="K",
        help="fit the RPR variance scales on the RPR chained over K validation frames (default 1: each frame)",
    )
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=5e-5)
    parser.add_argument("--weight-decay", type=float, default=5e-4)
    parser.add_argument("--dropout", type=float, default=0.5)
    parser.add_argument(
        "--resize",
        type=parse_resize,
        default=("shorter_side", 256),
        help="shorter_side=N or exact=HxW (default shorter_side=256)",
    )
    parser.add_argument("--max-skip", type=int, default=3, help="RPR pairs are i, i+s with s in 1..K (default 3)")
    parser.add_argument(
        "--time-reversal", action="store_true", help="also train the RPR on pairs played backwards (inverse motion)"
    )
    parser.add_argument("--color-jitter", action="store_true", help="ColorJitter(0.7, 0.7, 0.7, 0.5), for outdoors")
    parser.add_argument(
        "--train-split", default="train", help="split to train on ('all' for every sequence; default train)"
    )
    parser.add_argument(
        "--val-split", default="test", help="split to validate on each epoch ('none' to skip; default test)"
    )
    parser.add_argument(
        "--synthetic-scene",
        metavar="SCENE",
        help="train on views of this synthetic scene ('demo' or a seed) rendered afresh each epoch; "
        "--data then serves for validation",
    )
    parser.add_argument(
        "--textures",
        choices=("nearest", "bilinear"),
        default="nearest",
        help="with --synthetic-scene: how the renders sample the textures (vkfpos_filter.datasets.synthetic.Scene; "
        "default nearest); render the validation data alike (`vkfpos synth --textures`)",
    )
    parser.add_argument(
        "--synthetic-pairs", type=int, default=4000, metavar="N", help="rendered pairs per epoch (default 4000)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default 0: all cores)")
    parser.add_argument(
        "--device", default="cpu", help="torch device to train on, e.g. cuda or cuda:1 (default cpu; export on the CPU)"
    )
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    parser.add_argument("--paper-loss", action="store_true", help="the paper's 1/2 log sigma^2 term (see losses)")
    parser.add_argument("--full", action="store_true", help="also export the full apr/rpr models to OUT/full")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def seed_everything(seed):
    torch.manual_seed(seed)  # numpy draws come from explicit Generators seeded with the same seed


def _open(path, split):
    return open_dataset(path, None if split == "all" else split)


def _normalized(pose, mean, std):
    out = pose.clone()
    out[:, :3] = (out[:, :3] - mean) / std
    return out


def _encode(net, sequence, spec, batch=64):
    """Encoder features (N, D) of every frame of a sequence, in batches (call under torch.no_grad())."""
    features = []
    for start in range(0, len(sequence), batch):
        images = [preprocess(sequence.read_image(i), spec) for i in range(start, min(len(sequence), start + batch))]
        features.append(net.encoder(torch.from_numpy(np.stack(images)).to(_device(net))))
    return torch.cat(features)


def _device(net):
    """The device the network's weights are on."""
    return next(net.parameters()).device


def validate(net, sequences, spec, stats):
    """Validation errors on consecutive frames of the sequences.

    Returns the APR's median translation (m) and rotation (deg) errors and the
    RPR's RMS error over the RMS of the true motion, for translation and
    rotation: 1 is what predicting no motion scores, an RPR that sees motion
    goes below it.
    """
    net.eval()
    mean = np.asarray(stats["apr_translation_mean"])
    std = np.asarray(stats["apr_translation_std"])
    r_mean = np.asarray(stats["rpr_translation_mean"])
    r_std = np.asarray(stats["rpr_translation_std"])
    from vkfpos_filter.lie import se3

    t_errors, r_errors, rpr_errors, motions = [], [], [], []
    with torch.no_grad():
        for s in sequences:
            features = _encode(net, s, spec)
            pose, _ = net.apr_head(features)
            pose = pose.cpu().numpy().astype(np.float64)
            pose[:, :3] = mean + std * pose[:, :3]
            T = se3.from_pose_vector(pose)
            t_errors.append(translation_errors(T, s.poses))
            r_errors.append(rotation_errors(T, s.poses))
            relative, _ = net.rpr_head(features[:-1], features[1:])
            relative = relative.cpu().numpy().astype(np.float64)
            relative[:, :3] = r_mean + r_std * relative[:, :3]
            motion = se3.to_pose_vector(se3.inverse(s.poses[:-1]) @ s.poses[1:])
            rpr_errors.append(relative - motion)
            motions.append(motion)
    rpr_errors, motions = np.concatenate(rpr_errors), np.concatenate(motions)
    ratio = np.sqrt(np.mean(rpr_errors**2, axis=0) / np.maximum(np.mean(motions**2, axis=0), 1e-18))
    return {
        "val_median_m": float(np.median(np.concatenate(t_errors))),
        "val_median_deg": float(np.median(np.concatenate(r_errors))),
        "val_rpr_ratio_translation": float(np.sqrt(np.mean(ratio[:3] ** 2))),
        "val_rpr_ratio_rotation": float(np.sqrt(np.mean(ratio[3:] ** 2))),
    }


def _training_data(args, train_sequences, spec, pixel_mean, pixel_std):
    """The pair dataset (rendered afresh with --synthetic-scene) and the statistics the export records."""
    synthetic = None
    if args.synthetic_scene:
        from vkfpos_filter.datasets.synthetic import DEMO_SCENE_SEED, Scene

        seed = DEMO_SCENE_SEED if args.synthetic_scene == "demo" else int(args.synthetic_scene)
        scene = Scene(seed, textures=args.textures)
        width, height = _input_size(train_sequences[0], spec)[::-1]
        options = dict(
            pairs=args.synthetic_pairs,
            size=(width, height),
            max_skip=args.max_skip,
            time_reversal=args.time_reversal,
            seed=args.seed,
        )
        if args.render_once or args.motion == "direct":
            synthetic = RenderedPairs(
                scene, spec, bank=args.bank_pairs, cell=networks.DEPTH_STRIDE, progress=not args.quiet, **options
            )
        else:
            synthetic = SyntheticPairs(scene, spec, **options)
        (apr_mean, apr_std), (rpr_mean, rpr_std), rpr_rotation = synthetic.statistics()
        dataset = synthetic
    else:
        (apr_mean, apr_std), (rpr_mean, rpr_std), rpr_rotation = translation_stats(
            train_sequences, args.max_skip, args.time_reversal
        )
        dataset = PairDataset(
            train_sequences,
            spec,
            max_skip=args.max_skip,
            jitter=args.color_jitter,
            time_reversal=args.time_reversal,
            seed=args.seed,
            progress=not args.quiet,
        )
    stats = {
        "resize": resize_text(args.resize),
        "pixel_mean": list(map(float, pixel_mean)),
        "pixel_std": list(map(float, pixel_std)),
        "apr_translation_mean": apr_mean.tolist(),
        "apr_translation_std": apr_std.tolist(),
        "rpr_translation_mean": rpr_mean.tolist(),
        "rpr_translation_std": rpr_std.tolist(),
        "rpr_rotation_scale": rpr_rotation,
    }
    return dataset, synthetic, stats


def _training_device(name):
    """torch.device of --device, or exit saying why it cannot be used."""
    try:
        device = torch.device(name)
    except RuntimeError as error:
        sys.exit(f"--device {name!r}: {error}")
    if device.type == "cuda" and not torch.cuda.is_available():
        sys.exit(f"--device {name}: this torch has no usable CUDA device (torch {torch.__version__})")
    return device


def _network_and_optimizer(args, stats, checkpoint_path, input_size):
    """The network (pretrained backbone if asked), its optimizer, and the epoch and history to resume at."""
    net = networks.VKFPosNet(
        args.backbone, args.feature_dim, args.dropout, args.pooling, args.motion, image_size=input_size
    )
    net.set_statistics(stats)
    if args.pretrained:
        missing = networks.load_pretrained(net.encoder.backbone, args.pretrained)
        print(f"loaded {args.pretrained}" + (f"; missing keys: {missing}" if missing else ""))
    net.to(_training_device(args.device))
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    start_epoch, history = 0, []
    if args.resume:
        if not checkpoint_path.is_file():
            sys.exit(f"--resume: no checkpoint at {checkpoint_path}")
        checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=True)
        net.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        start_epoch, history = int(checkpoint["epoch"]), json.loads(checkpoint["history"])
        torch.set_rng_state(checkpoint["torch_rng"])
    return net, optimizer, start_epoch, history


def _train_epoch(net, optimizer, bar, stats, paper_loss, depth_weight=1.0):
    """One pass over the loader with the APR and RPR Gaussian NLLs (and, where the items carry inverse
    depths, the direct motion layer's depth loss): mean (L_APR, L_RPR, L_depth)."""

    device = _device(net)

    def tensor(key):
        return torch.tensor(stats[key], dtype=torch.float32, device=device)

    a_mean, a_std = tensor("apr_translation_mean"), tensor("apr_translation_std")
    r_mean, r_std = tensor("rpr_translation_mean"), tensor("rpr_translation_std")
    totals = np.zeros(3)
    for batch in bar:
        image_i, image_j, pose_i, pose_j, relative, *depths = (x.to(device) for x in batch)
        (p_i, s_i), (p_j, s_j), (p_r, s_r), predicted_depths = net.outputs(image_i, image_j)
        loss_apr = 0.5 * (
            pose_nll(p_i, s_i, _normalized(pose_i, a_mean, a_std), paper_form=paper_loss)
            + pose_nll(p_j, s_j, _normalized(pose_j, a_mean, a_std), paper_form=paper_loss)
        )
        loss_rpr = pose_nll(p_r, s_r, _normalized(relative, r_mean, r_std), paper_form=paper_loss)
        loss_depth = torch.zeros((), device=device)
        if depths and predicted_depths[0] is not None:
            loss_depth = sum(inverse_depth_loss(p, d) for p, d in zip(predicted_depths, depths, strict=True)) / 2
        loss = loss_apr + loss_rpr + depth_weight * loss_depth
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        totals += (loss_apr.item(), loss_rpr.item(), loss_depth.item())
        losses = {"L_APR": loss_apr, "L_RPR": loss_rpr, "L_depth": loss_depth}
        bar.set_postfix({name: f"{value.item():.3f}" for name, value in losses.items()})
    return totals / len(bar)


def _export_all(net, args, out, stats, input_size):
    parity = export_models(net, out, stats, input_size=input_size)
    if args.full:
        full = export_models(net, out / "full", stats, input_size=input_size, full=True)
        parity.update({f"full/{k}": v for k, v in full.items()})
    return parity


def train(args):
    seed_everything(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train_sequences = _open(args.data, args.train_split)
    val_sequences = [] if args.val_split == "none" else _open(args.data, args.val_split)
    stats_seqs = train_sequences[0].stats
    pixel_mean = stats_seqs.get("pixel_mean", IMAGENET_MEAN)
    pixel_std = stats_seqs.get("pixel_std", IMAGENET_STD)
    spec = image_spec(args.resize, pixel_mean, pixel_std)
    dataset, synthetic, stats = _training_data(args, train_sequences, spec, pixel_mean, pixel_std)
    checkpoint_path = out / "checkpoint.pt"
    input_size = _input_size(train_sequences[0], spec)
    net, optimizer, start_epoch, history = _network_and_optimizer(args, stats, checkpoint_path, input_size)
    generator = torch.Generator().manual_seed(args.seed + start_epoch)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=args.batch, shuffle=True, generator=generator, drop_last=len(dataset) > args.batch
    )
    started = time.perf_counter()
    for epoch in range(start_epoch, args.epochs):
        net.train()
        if synthetic is not None:
            synthetic.epoch = epoch
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{args.epochs}", unit="batch", disable=args.quiet)
        l_apr, l_rpr, l_depth = _train_epoch(net, optimizer, bar, stats, args.paper_loss, args.depth_weight)
        entry = {"epoch": epoch + 1, "L_APR": l_apr, "L_RPR": l_rpr}
        if args.motion == "direct":
            entry["L_depth"] = l_depth
        if val_sequences and ((epoch + 1) % args.val_every == 0 or epoch + 1 == args.epochs):
            entry.update(validate(net, val_sequences, spec, stats))
        history.append(entry)
        print(json.dumps(entry), flush=True)
        state = {"model": net.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch + 1}
        torch.save({**state, "history": json.dumps(history), "torch_rng": torch.get_rng_state()}, checkpoint_path)
    elapsed = time.perf_counter() - started
    calibration = None
    if val_sequences and not args.no_calibrate:
        calibration = calibrate_heads(net, val_sequences, spec, stats, rpr_horizon=args.rpr_calibration_horizon)
        print(f"variance scales fitted on the validation split: {json.dumps(calibration)}")
    parity = _export_all(net.to("cpu"), args, out, stats, input_size)
    summary = {
        "config": net.config,
        "stats": stats,
        "history": history,
        "seconds": elapsed,
        "parity": parity,
        "calibration": calibration,
        "args": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()},
    }
    (out / "training.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"exported ONNX models to {out} (parity max abs diff {max(parity.values()):.2e})")
    return summary


def _block_nees(pose, log_var, target):
    """NEES per block (translation, rotation) of (N, 6) predictions with block log-variances (N, 2)."""
    return [
        ((pose[:, block] - target[:, block]) ** 2).sum(1) * np.exp(-log_var[:, column])
        for block, column in ((slice(0, 3), 0), (slice(3, 6), 1))
    ]


def median_scale(nees):
    """The variance factor that puts the NEES's median (3 axes) at the chi-square median: robust to gross
    errors."""
    return float(np.median(nees) / CHI2_MEDIAN[3])


def nll_scale(nees):
    """The variance factor that minimizes the Gaussian NLL of errors with these NEES (3 axes): mean / 3."""
    return float(np.mean(nees) / 3.0)


def _chained_nees(pose, log_var, poses, r_mean, r_std, horizon):
    """NEES per block (translation, rotation) of the RPR chained over ``horizon`` frames of one sequence.

    pose (N-1, 6) and log_var (N-1, 2) are the RPR outputs for consecutive frames
    (translation normalized), poses (N, 4, 4) the ground truth. The chained
    covariance is the sum of the steps' (block-isotropic, so rotation-invariant)
    covariances; the error is that of the composed relative pose.
    """
    from vkfpos_filter.lie import se3

    metric = pose.astype(np.float64)
    metric[:, :3] = r_mean + r_std * metric[:, :3]
    prefix = [np.eye(4)]
    for U in se3.from_pose_vector(metric):
        prefix.append(prefix[-1] @ U)
    prefix = np.stack(prefix)
    var = np.exp(log_var.astype(np.float64))
    var_t = np.concatenate(([np.zeros(3)], np.cumsum(var[:, :1] * r_std**2, axis=0)))  # per axis, metric
    var_r = np.concatenate(([0.0], np.cumsum(var[:, 1])))
    k = np.arange(len(poses) - horizon)
    chained = se3.inverse(prefix[k]) @ prefix[k + horizon]
    truth = se3.inverse(poses[k]) @ poses[k + horizon]
    e_t = chained[:, :3, 3] - truth[:, :3, 3]
    e_r = se3.to_pose_vector(se3.inverse(truth) @ chained)[:, 3:]
    nees_t = (e_t**2 / (var_t[k + horizon] - var_t[k])).sum(1)
    nees_r = (e_r**2).sum(1) / (var_r[k + horizon] - var_r[k])
    return nees_t, nees_r


def calibrate_heads(net, sequences, spec, stats, *, rpr_horizon=1):
    """Fit one variance factor per block on held-out sequences and fold them into the log-variance biases.

    Learned variances are fitted on training images the network has come to know
    and are overconfident elsewhere; this is temperature scaling on the
    validation split. The APR's factors put its median NEES at the chi-square median
    (:func:`median_scale`, robust to its gross errors); the RPR's minimize the Gaussian NLL
    (:func:`nll_scale`). Targets are in the networks' normalized units. With
    ``rpr_horizon`` K > 1 the RPR's factors make the RPR chained over K frames
    consistent instead of each frame alone: an RPR whose errors persist from
    frame to frame (a bias) is overconfident once chained, which is how the filter
    uses it between APR corrections. Returns the folded factors (``apr``, ``rpr``) and, for the record,
    the RPR's frame-by-frame NLL factors (``rpr_frame_by_frame``).
    """
    net.eval()
    a_mean, a_std = np.asarray(stats["apr_translation_mean"]), np.asarray(stats["apr_translation_std"])
    r_mean, r_std = np.asarray(stats["rpr_translation_mean"]), np.asarray(stats["rpr_translation_std"])
    apr, rpr, chained = [], [], []
    from vkfpos_filter.lie import se3

    with torch.no_grad():
        for s in sequences:
            features = _encode(net, s, spec)
            pose, log_var = net.apr_head(features)
            target = se3.to_pose_vector(s.poses)
            target[:, :3] = (target[:, :3] - a_mean) / a_std
            apr.append((pose.cpu().numpy(), log_var.cpu().numpy(), target))
            pose, log_var = net.rpr_head(features[:-1], features[1:])
            target = se3.to_pose_vector(se3.inverse(s.poses[:-1]) @ s.poses[1:])
            target[:, :3] = (target[:, :3] - r_mean) / r_std
            rpr.append((pose.cpu().numpy(), log_var.cpu().numpy(), target))
            if rpr_horizon > 1 and len(s) > rpr_horizon:
                chained.append(_chained_nees(*rpr[-1][:2], s.poses, r_mean, r_std, rpr_horizon))
    result = {}
    for name, head, data in (("apr", net.apr_head.head, apr), ("rpr", net.rpr_head.head, rpr)):
        pose, log_var, target = (np.concatenate(x) for x in zip(*data, strict=True))
        nees = _block_nees(pose, log_var, target)
        scales = [median_scale(n) if name == "apr" else nll_scale(n) for n in nees]
        if name == "rpr":
            result["rpr_frame_by_frame"] = list(scales)
            if chained:
                scales = [nll_scale(np.concatenate(n)) for n in zip(*chained, strict=True)]
        with torch.no_grad():
            head.log_var_translation.bias += float(np.log(scales[0]))
            head.log_var_rotation.bias += float(np.log(scales[1]))
        result[name] = scales
    return result


def _input_size(sequence, spec):
    return preprocess(sequence.read_image(0), spec).shape[1:]


def main(argv=None):
    return train(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
