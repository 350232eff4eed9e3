"""The torch side (models/vkfpos_models): networks, losses, training, export parity."""

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the torch side needs the [train] extra (pip install -e '.[train]')")

from vkfpos_models import networks  # noqa: E402
from vkfpos_models.export import export_models  # noqa: E402
from vkfpos_models.losses import gaussian_nll, pose_nll  # noqa: E402
from vkfpos_models.train import main as train_main  # noqa: E402

from vkfpos_filter.cli import main  # noqa: E402
from vkfpos_filter.datasets.synthetic import write_dataset  # noqa: E402
from vkfpos_filter.networks.onnx_models import load_models  # noqa: E402


def test_losses_equal_a_hand_computation():
    pose = torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]])
    target = torch.tensor([[1.5, 2.0, 2.0, 0.1, 0.0, 0.3]])
    log_var = torch.tensor([[math.log(0.25), math.log(0.01)]])
    t_sq, r_sq = 0.25 + 1.0, 0.04
    exact = 0.5 * t_sq / 0.25 + 1.5 * math.log(0.25) + 0.5 * r_sq / 0.01 + 1.5 * math.log(0.01)
    paper = 0.5 * t_sq / 0.25 + 0.5 * math.log(0.25) + 0.5 * r_sq / 0.01 + 0.5 * math.log(0.01)
    assert pose_nll(pose, log_var, target).item() == pytest.approx(exact, rel=1e-6)
    assert pose_nll(pose, log_var, target, paper_form=True).item() == pytest.approx(paper, rel=1e-6)


def test_exact_loss_is_minimized_by_the_per_axis_variance():
    torch.manual_seed(0)
    errors = torch.randn(20_000, 3) * 0.3
    s = torch.zeros(1, requires_grad=True)
    optimizer = torch.optim.Adam([s], lr=0.05)
    for _ in range(400):
        optimizer.zero_grad()
        loss = gaussian_nll(errors, s.expand(len(errors), 1), torch.zeros_like(errors)).mean()
        loss.backward()
        optimizer.step()
    assert math.exp(s.item()) == pytest.approx(0.09, rel=0.05)  # sigma^2 per axis


def _torchvision_resnet18_state_dict():
    """Keys and shapes of torchvision's resnet18, written out from its architecture."""
    state = {"conv1.weight": torch.randn(64, 3, 7, 7)}

    def bn(prefix, c):
        state.update(
            {
                f"{prefix}.weight": torch.rand(c),
                f"{prefix}.bias": torch.randn(c),
                f"{prefix}.running_mean": torch.randn(c),
                f"{prefix}.running_var": torch.rand(c) + 0.5,
                f"{prefix}.num_batches_tracked": torch.tensor(7),
            }
        )

    bn("bn1", 64)
    inplanes = 64
    for stage, planes in enumerate((64, 128, 256, 512), start=1):
        for block in range(2):
            p = f"layer{stage}.{block}"
            state[f"{p}.conv1.weight"] = torch.randn(planes, inplanes if block == 0 else planes, 3, 3)
            bn(f"{p}.bn1", planes)
            state[f"{p}.conv2.weight"] = torch.randn(planes, planes, 3, 3)
            bn(f"{p}.bn2", planes)
            if block == 0 and stage > 1:
                state[f"{p}.downsample.0.weight"] = torch.randn(planes, inplanes, 1, 1)
                bn(f"{p}.downsample.1", planes)
        inplanes = planes
    state["fc.weight"], state["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    return state


def test_torchvision_checkpoint_loads_by_key_name(tmp_path):
    state = _torchvision_resnet18_state_dict()
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    backbone = networks.make_backbone("resnet18")
    assert networks.load_pretrained(backbone, path) == []
    assert torch.equal(backbone.layer3[0].downsample[0].weight, state["layer3.0.downsample.0.weight"])
    assert torch.equal(backbone.bn1.running_var, state["bn1.running_var"])
    with pytest.raises(ValueError, match="shape mismatch|do(es)? not have"):
        networks.load_pretrained(networks.make_backbone("tiny"), path)


def test_checkpoints_cannot_run_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pth"
    torch.save({"conv1.weight": Evil()}, path)
    with pytest.raises(Exception, match="[Ww]eights only|weights_only|Unsupported"):
        networks.load_pretrained(networks.make_backbone("resnet18"), path)


def test_a_training_step_lowers_the_loss():
    torch.manual_seed(1)
    net = networks.VKFPosNet("tiny", feature_dim=32, dropout=0.0)
    images = torch.randn(8, 3, 32, 40)
    target = torch.randn(8, 6)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)

    def loss():
        pose, log_var = net.apr_head(net.encoder(images))
        return pose_nll(pose, log_var, target)

    before = loss().item()
    for _ in range(20):
        optimizer.zero_grad()
        value = loss()
        value.backward()
        optimizer.step()
    assert loss().item() < before - 0.1


def _shifted_pattern(shift, brightness=1.0):
    """A smooth grey image (1, 3, 96, 128) moved right by ``shift`` pixels."""
    y, x = np.mgrid[0:96, 0:128].astype(np.float32)
    grey = np.sin(0.1 * (x - shift)) * np.cos(0.07 * y) + 0.5 * np.sin(0.05 * (x - shift) + 0.09 * y)
    return torch.from_numpy(np.broadcast_to(brightness * grey, (1, 3, 96, 128)).copy())


def test_motion_features_measure_sub_pixel_shifts():
    thumbnail, flow = networks.GreyThumbnail(), networks.LucasKanadeFlow()
    still = thumbnail(_shifted_pattern(0.0))
    assert torch.allclose(thumbnail(_shifted_pattern(0.0, brightness=1.3)), still, atol=1e-5)  # blind to the light
    for shift in (-2.0, 1.0, 2.0):  # image pixels; the thumbnail is 4x smaller
        u, v = flow(still, thumbnail(_shifted_pattern(shift)))[0, :24].reshape(2, 12)
        assert abs(float(u.median()) - shift / 4) < 0.1 * abs(shift / 4) and float(v.abs().median()) < 0.02
    assert torch.allclose(flow(still, still)[0, :24], torch.zeros(24), atol=1e-6)


def test_motion_network_shapes():
    net = networks.VKFPosNet("tiny", feature_dim=32, motion=True).eval()
    image = torch.randn(2, 3, 96, 128)
    feature = net.encoder(image)
    assert feature.shape == (2, 32 + 24 * 32)
    (pose, log_var), _, (relative, relative_log_var) = net(image, image)
    assert pose.shape == relative.shape == (2, 6) and log_var.shape == relative_log_var.shape == (2, 2)
    with pytest.raises(ValueError, match="grid 5x4"):
        networks.LucasKanadeFlow(grids=((5, 4),))


@pytest.mark.parametrize("motion", [False, True])
def test_export_parity_and_contract(tmp_path, motion):
    net = networks.VKFPosNet("tiny", feature_dim=64, motion=motion)
    stats = {
        "resize": "exact=48x64",
        "pixel_mean": [0.5, 0.5, 0.5],
        "pixel_std": [0.25, 0.25, 0.25],
        "apr_translation_mean": [1, 2, 3],
        "apr_translation_std": [2, 2, 2],
        "rpr_translation_mean": [0, 0, 0],
        "rpr_translation_std": [0.01, 0.01, 0.01],
    }
    size = (96, 128) if motion else (48, 64)
    stats["resize"] = "exact={}x{}".format(*size)
    parity = export_models(net, tmp_path / "shared", stats, input_size=size)
    assert set(parity) == {"encoder.onnx", "apr_head.onnx", "rpr_head.onnx"} and max(parity.values()) <= 1e-4
    full = export_models(net, tmp_path / "full", stats, input_size=size, full=True)
    assert set(full) == {"apr.onnx", "rpr.onnx"} and max(full.values()) <= 1e-4
    shared_models, full_models = load_models(tmp_path / "shared"), load_models(tmp_path / "full")
    assert shared_models.shared and not full_models.shared
    spec = shared_models.apr_head.spec
    assert np.allclose(spec.translation_mean, [1, 2, 3]) and spec.rotation == "rotvec"
    # same input through both forms, with dropout off
    image = np.random.default_rng(0).standard_normal((3, 3) + size).astype(np.float32)
    feature = shared_models.encoder(image=image)["feature"]
    a = shared_models.apr_head(feature=feature)["pose"]
    b = full_models.apr(image=image)["pose"]
    assert np.abs(a - b).max() < 1e-4


def test_short_training_run_gives_models_vkfpos_run_accepts(tmp_path, capsys):
    data = write_dataset(tmp_path / "data", frames=10, sequences=3, seed=4, size=(40, 30), progress=False)
    out = tmp_path / "trained"
    args = [
        "--data",
        str(data),
        "--out",
        str(out),
        "--backbone",
        "tiny",
        "--feature-dim",
        "32",
        "--epochs",
        "1",
        "--batch",
        "8",
        "--lr",
        "1e-3",
        "--resize",
        "exact=30x40",
        "--quiet",
    ]
    summary = train_main(args)
    assert summary["history"][0]["epoch"] == 1 and "val_median_m" in summary["history"][0]
    assert max(summary["parity"].values()) <= 1e-4
    # resumable: a second epoch continues from the checkpoint
    args[args.index("--epochs") + 1] = "2"
    resumed = train_main(args + ["--resume"])
    assert [h["epoch"] for h in resumed["history"]] == [1, 2]
    assert json.loads((out / "training.json").read_text())["stats"]["resize"] == "exact=30x40"
    assert (
        main(["run", "--models", str(out), str(data), "-o", str(tmp_path / "o.tum"), "--split", "test", "--quiet"]) == 0
    )
    assert "temporal (EKF)" in capsys.readouterr().out


def test_training_on_views_rendered_afresh(tmp_path):
    from vkfpos_models.data import SyntheticPairs, image_spec

    from vkfpos_filter.datasets.synthetic import Scene

    spec = image_spec(("exact", (24, 32)), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    pairs = SyntheticPairs(Scene(3), spec, pairs=4, size=(32, 24), seed=1)
    first = pairs[0]
    assert first[0].shape == (3, 24, 32) and first[4].shape == (6,)
    assert torch.equal(pairs[0][0], first[0])  # deterministic per (seed, epoch, index)
    pairs.epoch = 1
    assert not torch.equal(pairs[0][0], first[0])  # a new view next epoch
    data = write_dataset(tmp_path / "val", frames=6, sequences=2, seed=3, size=(32, 24), scene=Scene(3), progress=False)
    summary = train_main(
        [
            "--data",
            str(data),
            "--train-split",
            "test",
            "--out",
            str(tmp_path / "m"),
            "--backbone",
            "tiny",
            "--feature-dim",
            "16",
            "--epochs",
            "1",
            "--batch",
            "4",
            "--resize",
            "exact=24x32",
            "--synthetic-scene",
            "3",
            "--synthetic-pairs",
            "8",
            "--motion",
            "--rpr-calibration-horizon",
            "3",
            "--quiet",
        ]
    )
    entry = summary["history"][0]
    assert entry["epoch"] == 1 and load_models(tmp_path / "m").shared
    assert 0 < entry["val_rpr_ratio_translation"] < 10 and 0 < entry["val_rpr_ratio_rotation"] < 10
    assert summary["config"]["motion"] and all(s > 0 for s in summary["calibration"]["rpr"])


def test_synthetic_pairs_move_like_a_handheld_camera_under_one_light():
    from vkfpos_models.data import SyntheticPairs, image_spec

    from vkfpos_filter.datasets.synthetic import Scene, scene_trajectory
    from vkfpos_filter.lie import se3

    spec = image_spec(("exact", (24, 32)), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    pairs = SyntheticPairs(Scene(3), spec, size=(32, 24), max_skip=2, seed=1, noise=0.0)
    _, poses = scene_trajectory(Scene(3), 300, 12345)
    handheld = np.linalg.norm(se3.to_pose_vector(se3.inverse(poses[:-1]) @ poses[1:])[:, :3], axis=1).mean()
    bank = np.linalg.norm(se3.to_pose_vector(pairs.motions)[:, :3], axis=1).mean()
    assert handheld < bank < 2 * handheld  # skips 1 and 2 of handheld paths
    bank_vectors = se3.to_pose_vector(pairs.motions)
    for i in range(8):  # each pair's motion comes from the bank (or is none, where it would leave the room)
        relative = pairs[i][4].numpy()
        assert np.abs(bank_vectors - relative).max(axis=1).min() < 1e-6 or not relative.any()
    for i in range(8):  # both frames under the same light, up to a drift of a few frames
        image_i, image_j = pairs[i][0].numpy(), pairs[i][1].numpy()
        assert abs(image_j.mean() / image_i.mean() - 1) < 0.06


def test_time_reversal_plays_motions_backwards(tmp_path):
    from vkfpos_models.data import PairDataset, SyntheticPairs, image_spec, translation_stats

    from vkfpos_filter.datasets import open_dataset
    from vkfpos_filter.datasets.synthetic import Scene
    from vkfpos_filter.lie import se3

    spec = image_spec(("exact", (24, 32)), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    forward = SyntheticPairs(Scene(3), spec, size=(32, 24), max_skip=2, seed=1).motions
    both = SyntheticPairs(Scene(3), spec, size=(32, 24), max_skip=2, seed=1, time_reversal=True).motions
    assert len(both) == 2 * len(forward) and np.allclose(both[len(forward) :] @ forward, np.eye(4), atol=1e-12)
    mean = np.abs(se3.to_pose_vector(both).mean(0))
    assert mean.max() < 0.01 * np.abs(se3.to_pose_vector(forward).mean(0)).max()  # no preferred direction
    data = write_dataset(tmp_path / "d", frames=8, sequences=2, seed=3, size=(32, 24), scene=Scene(3), progress=False)
    sequences = open_dataset(data)
    pairs = PairDataset(sequences, spec, max_skip=1, time_reversal=True, seed=0, progress=False)
    relative = np.stack([pairs[i][4].numpy() for i in range(len(pairs))])
    steps = np.concatenate([se3.to_pose_vector(se3.inverse(s.poses[:-1]) @ s.poses[1:]) for s in sequences])
    backwards = np.concatenate([se3.to_pose_vector(se3.inverse(s.poses[1:]) @ s.poses[:-1]) for s in sequences])
    played_backwards = np.abs(relative - backwards).max(axis=1) < 1e-6
    assert np.all(played_backwards | (np.abs(relative - steps).max(axis=1) < 1e-6))
    assert 0 < played_backwards.sum() < len(pairs)
    (_, _), (mean_both, _), _ = translation_stats(sequences, 1, time_reversal=True)
    (_, _), (mean_forward, _), _ = translation_stats(sequences, 1)
    assert np.abs(mean_both).max() < 0.2 * np.abs(mean_forward).max()


def test_chained_rpr_calibration_sees_a_bias():
    from vkfpos_models.train import _chained_nees

    from vkfpos_filter.datasets.synthetic import Scene, scene_trajectory
    from vkfpos_filter.lie import se3
    from vkfpos_filter.workflows.calibration import CHI2_MEDIAN

    _, poses = scene_trajectory(Scene(3), 3000, 7)
    truth = se3.to_pose_vector(se3.inverse(poses[:-1]) @ poses[1:])
    sigma_t, sigma_r = 2e-3, 2e-3  # m, rad per axis
    log_var = np.log(np.tile([sigma_t**2, sigma_r**2], (len(truth), 1)))
    rng = np.random.default_rng(0)
    white = truth + rng.normal(size=truth.shape) * np.repeat([sigma_t, sigma_r], 3)
    biased = truth + [sigma_t, 0, 0, sigma_r, 0, 0]  # one sigma a frame, always the same way
    zero, one = np.zeros(3), np.ones(3)
    for horizon in (1, 20):
        scales = [np.median(n) / CHI2_MEDIAN[3] for n in _chained_nees(white, log_var, poses, zero, one, horizon)]
        assert np.allclose(scales, 1.0, atol=0.25)  # white errors with the right variance stay consistent
    bias_scales = [np.median(n) / CHI2_MEDIAN[3] for n in _chained_nees(biased, log_var, poses, zero, one, 20)]
    assert min(bias_scales) > 5  # chained, a bias grows like K^2 against a variance growing like K
