"""The torch side (models/vkfpos_models): networks, losses, training, export parity."""

import json
import math

import numpy as np
import pytest
import torch
from vkfpos_models import networks
from vkfpos_models.export import export_models
from vkfpos_models.losses import gaussian_nll, pose_nll
from vkfpos_models.train import main as train_main

from vkfpos_filter.cli import main
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.onnx_models import load_models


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


def test_export_parity_and_contract(tmp_path):
    net = networks.VKFPosNet("tiny", feature_dim=64)
    stats = {
        "resize": "exact=48x64",
        "pixel_mean": [0.5, 0.5, 0.5],
        "pixel_std": [0.25, 0.25, 0.25],
        "apr_translation_mean": [1, 2, 3],
        "apr_translation_std": [2, 2, 2],
        "rpr_translation_mean": [0, 0, 0],
        "rpr_translation_std": [0.01, 0.01, 0.01],
    }
    parity = export_models(net, tmp_path / "shared", stats, input_size=(48, 64))
    assert set(parity) == {"encoder.onnx", "apr_head.onnx", "rpr_head.onnx"} and max(parity.values()) <= 1e-4
    full = export_models(net, tmp_path / "full", stats, input_size=(48, 64), full=True)
    assert set(full) == {"apr.onnx", "rpr.onnx"} and max(full.values()) <= 1e-4
    shared_models, full_models = load_models(tmp_path / "shared"), load_models(tmp_path / "full")
    assert shared_models.shared and not full_models.shared
    spec = shared_models.apr_head.spec
    assert np.allclose(spec.translation_mean, [1, 2, 3]) and spec.rotation == "rotvec"
    # same input through both forms, with dropout off
    image = np.random.default_rng(0).standard_normal((3, 3, 48, 64)).astype(np.float32)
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
            "--quiet",
        ]
    )
    assert summary["history"][0]["epoch"] == 1 and load_models(tmp_path / "m").shared
