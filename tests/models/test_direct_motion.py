"""The direct motion layer (models/vkfpos_models/direct_motion.py) and the network built on it: its
arithmetic against torch's and the library's, the motion it reads from rendered pairs given the exact
depth, its export, and the rendered training pairs that carry the depth it learns from."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the torch side needs the [train] extra (pip install -e '.[train]')")

from vkfpos_models import networks  # noqa: E402
from vkfpos_models.direct_motion import PhotometricMotion, cholesky_solve, rotation_matrix  # noqa: E402
from vkfpos_models.export import export_models  # noqa: E402
from vkfpos_models.train import nll_scale  # noqa: E402

from vkfpos_filter.datasets.synthetic import Scene, scene_trajectory  # noqa: E402
from vkfpos_filter.lie import se3, so3  # noqa: E402
from vkfpos_filter.networks.onnx_models import load_models  # noqa: E402

SIZE = (256, 192)  # the demo models' (width, height)


def test_the_unrolled_cholesky_solves_as_torch_does():
    generator = torch.Generator().manual_seed(0)
    A = torch.randn(5, 6, 6, generator=generator, dtype=torch.float64)
    H = A @ A.transpose(1, 2) + 0.1 * torch.eye(6, dtype=torch.float64)
    g = torch.randn(5, 6, generator=generator, dtype=torch.float64)
    assert torch.allclose(cholesky_solve(H, g), torch.linalg.solve(H, g), atol=1e-10)


def test_rodrigues_equals_the_library_exponential():
    theta = np.random.default_rng(1).normal(0.0, 0.5, (7, 3))
    theta[0] = 0.0
    R = rotation_matrix(torch.tensor(theta)).numpy()
    np.testing.assert_allclose(R, so3.exp(theta), atol=1e-9)


def _grey(image):
    g = image.mean(axis=2).astype(np.float32)
    return (g - g.mean()) / g.std()


@pytest.fixture(scope="module")
def rendered_pairs():
    """Eight consecutive pairs of a demo-room trajectory at 256x192 (bilinear textures, 8-bit noise), the
    first frame's inverse depth on 8x8-pixel cells, and the true motions."""
    scene = Scene.demo("bilinear")
    _, poses = scene_trajectory(scene, 80, 8801)
    width, height = SIZE
    rng = np.random.default_rng(0)
    prev, curr, depth, motion = [], [], [], []
    for k in range(0, 80, 10):
        images = []
        for T in (poses[k], poses[k + 1]):
            image = scene.render(T, width, height) + rng.normal(0.0, 0.01, (height, width, 3))
            images.append(_grey(np.round(np.clip(image, 0.0, 1.0) * 255.0) / 255.0))
        prev.append(images[0])
        curr.append(images[1])
        z = scene.depth(poses[k], width, height)
        depth.append((1.0 / z).reshape(height // 8, 8, width // 8, 8).mean(axis=(1, 3)))
        motion.append(se3.to_pose_vector(se3.inverse(poses[k]) @ poses[k + 1]))
    as_tensor = (torch.tensor(np.array(x), dtype=torch.float32)[:, None] for x in (prev, curr, depth))
    return *as_tensor, np.array(motion)


def test_the_alignment_reads_the_motion_given_the_exact_depth(rendered_pairs):
    """With the exact inverse depth the layer recovers a frame's motion (about 1.5 pixels) to a small
    share of it: RMS error under 0.2 of the motion in translation and 0.1 in rotation (1 is predicting
    no motion); two identical frames give no motion."""
    prev, curr, depth, motion = rendered_pairs
    layer = PhotometricMotion((1.8, 2.4), levels=3, iterations=(2, 2, 1))
    with torch.no_grad():
        t, theta, stats = layer(prev, curr, depth)
        still, _, _ = layer(prev, prev, depth)
    estimate = torch.cat((t, theta), dim=1).numpy()
    ratio = [np.sqrt(np.mean((estimate[:, b] - motion[:, b]) ** 2) / np.mean(motion[:, b] ** 2))
             for b in (slice(0, 3), slice(3, 6))]  # fmt: skip
    assert ratio[0] < 0.2 and ratio[1] < 0.1, ratio
    assert float(still.abs().max()) < 1e-5 and stats.shape == (len(motion), 8)
    with pytest.raises(ValueError, match="2 iteration counts for 3 levels"):
        PhotometricMotion((1.8, 2.4), levels=3, iterations=(2, 2))


def test_the_direct_network_exports_with_parity_and_loads(tmp_path):
    net = networks.VKFPosNet("tiny", feature_dim=32, motion="direct", image_size=(96, 128))
    stats = {"resize": "exact=96x128", "pixel_mean": [0.5] * 3, "pixel_std": [0.25] * 3,
             "apr_translation_mean": [1, 2, 3], "apr_translation_std": [2, 2, 2],
             "rpr_translation_mean": [0, 0, 0], "rpr_translation_std": [0.01, 0.01, 0.01],
             "rpr_rotation_scale": 0.01}  # fmt: skip
    net.set_statistics(stats)
    feature, depth = net.encoder.features(torch.randn(2, 3, 96, 128))
    assert feature.shape == (2, 32 + 12 * 16 + 96 * 128) and depth.shape == (2, 1, 12, 16)
    parity = export_models(net, tmp_path / "m", stats, input_size=(96, 128))
    assert max(parity.values()) <= 1e-4
    models = load_models(tmp_path / "m")
    assert models.shared and models.rpr_head.spec.role == "rpr_head"
    with pytest.raises(ValueError, match="needs the image size"):
        networks.VKFPosNet("tiny", motion="direct")
    with pytest.raises(ValueError, match="that 8 divides"):
        networks.VKFPosNet("tiny", motion="direct", image_size=(90, 128))


def test_rendered_pairs_carry_their_inverse_depth_and_reuse_their_renders():
    from vkfpos_models.data import RenderedPairs, image_spec

    scene = Scene(3)
    spec = image_spec(("exact", (24, 32)), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    pairs = RenderedPairs(scene, spec, pairs=2, bank=3, size=(32, 24), workers=1, progress=False, seed=2)
    image_i, image_j, _, _, relative, depth_i, depth_j = pairs[0]
    T_i, T_j = pairs.bank_poses[0]
    z = scene.depth(T_i, 32, 24)
    np.testing.assert_allclose(depth_i[0].numpy(), (1 / z).reshape(3, 8, 4, 8).mean(axis=(1, 3)), rtol=1e-5)
    assert depth_j.shape == (1, 3, 4) and image_i.shape == (3, 24, 32)
    np.testing.assert_allclose(relative.numpy(), se3.to_pose_vector(se3.inverse(T_i) @ T_j), atol=1e-6)
    pairs.epoch = 1  # the next pairs of the bank: its third, then its first again, under another light
    assert pairs.bank_poses[2] is not None and torch.equal(pairs[1][6], pairs.inverse_depth[0, 1][None])


def test_the_nll_factor_is_the_mean_nees_over_three():
    nees = np.random.default_rng(0).chisquare(3, 100_000) * 2.5
    assert nll_scale(nees) == pytest.approx(2.5, rel=0.02)
