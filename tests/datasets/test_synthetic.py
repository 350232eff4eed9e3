"""The synthetic renderer, checked geometrically, and the dataset it writes."""

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vkfpos_filter.cli import main
from vkfpos_filter.datasets import open_dataset
from vkfpos_filter.datasets.synthetic import (
    ROOM_FACES,
    WALL_MARGIN,
    Augmentation,
    Scene,
    path_in_scene,
    render_sequence,
    scene_trajectory,
)
from vkfpos_filter.errors import InputError
from vkfpos_filter.lie import se3

LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera z along world +x, y down


def _pose(R, c):
    return se3.from_rotation_translation(R, np.asarray(c, float))


@pytest.fixture(scope="module")
def scene():
    return Scene(seed=5)


def test_camera_facing_a_wall_sees_it_everywhere(scene):
    T = _pose(LOOK_X, [2.0, 2.0, 1.3])
    depth, surface, axis, points = scene.trace(T, 40, 30)
    assert np.all(surface.reshape(30, 40)[10:20, 15:25] == 1)  # the x = W wall, straight ahead
    assert depth.reshape(30, 40)[15, 20] == pytest.approx(scene.size[0] - 2.0, rel=1e-3)
    x, y, z = points[:, 15 * 40 + 20]
    assert x == pytest.approx(scene.size[0]) and y == pytest.approx(2.0 - 0.5 / 36 * 2.0) and z < 1.3
    image = scene.render(T, 40, 30)
    # the pixel shows the wall's texture at its hit point, shaded by a grey factor
    texel = scene.textures[1][int(np.floor(z * 64)) % 256, int(np.floor(y * 64)) % 256]
    ratio = image[15, 20] / np.maximum(texel, 1e-3)
    assert np.allclose(ratio, ratio[0], rtol=1e-4)  # a grey shading factor of the true texel colour


def test_looking_down_sees_the_floor_below_the_horizon(scene):
    tilt = se3.exp([0, 0, 0, -0.5, 0, 0])[:3, :3]  # pitch down
    T = _pose(LOOK_X @ tilt, [2.0, 2.0, 1.3])
    _, surface, _, points = scene.trace(T, 40, 30)
    surface = surface.reshape(30, 40)
    floor = ROOM_FACES.index((2, 0))
    assert np.all(surface[-3:, 18:22] == floor) and np.all(surface[:3, 18:22] != floor)
    assert np.allclose(points[2][surface.ravel() == floor], 0.0, atol=1e-9)


def test_box_appears_where_its_corners_project(scene):
    lo, hi = scene.box_lo[0], scene.box_hi[0]
    centre = 0.5 * (lo + hi)
    c = np.array([centre[0], centre[1], 2.3])  # above the box, looking straight down
    R_down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # z forward = world -z
    T = _pose(R_down, c)
    width, height = 64, 48
    _, surface, _, _ = scene.trace(T, width, height)
    box_pixels = np.argwhere(surface.reshape(height, width) == len(ROOM_FACES))
    K = Scene.intrinsics(width, height)
    corners = np.array([[x, y, hi[2]] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    cam = (corners - c) @ R_down  # R^T (p - c)
    uv = (K @ cam.T).T
    uv = uv[:, :2] / uv[:, 2:]
    (v0, u0), (v1, u1) = box_pixels.min(axis=0), box_pixels.max(axis=0)
    assert u0 == pytest.approx(uv[:, 0].min(), abs=1.5) and u1 == pytest.approx(uv[:, 0].max() - 1, abs=1.5)
    assert v0 == pytest.approx(uv[:, 1].min(), abs=1.5) and v1 == pytest.approx(uv[:, 1].max() - 1, abs=1.5)


def test_moving_the_camera_right_moves_the_image_left(scene):
    width, height = 160, 120
    T = _pose(LOOK_X, [1.5, 2.0, 1.4])
    moved = T @ se3.exp([0.05, 0, 0, 0, 0, 0])  # 5 cm along the camera's x (right)
    a, b = (scene.render(X, width, height).mean(axis=2) for X in (T, moved))
    shifts = range(-12, 13)
    errors = [np.mean((a[:, 20:-20] - np.roll(b, s, axis=1)[:, 20:-20]) ** 2) for s in shifts]
    shift = list(shifts)[int(np.argmin(errors))]
    depth = scene.size[0] - 1.5
    expected = 0.9 * width * 0.05 / depth  # fx * dx / depth pixels
    assert shift > 0  # b rolled right matches a: the content of b moved left
    assert shift == pytest.approx(expected, abs=1.0)


def test_deterministic_and_augmentations(scene):
    _, poses = scene_trajectory(scene, 5, seed=1)
    first = [img.tobytes() for img in render_sequence(scene, poses, 32, 24)]
    again = [img.tobytes() for img in render_sequence(Scene(seed=5), poses, 32, 24)]
    assert first == again
    augmented = list(render_sequence(scene, poses, 32, 24, augmentation=Augmentation(0.3, 3, 0.02), seed=2))
    assert augmented[0].shape == (24, 32, 3) and augmented[0].dtype == np.uint8
    assert any(a.tobytes() != b for a, b in zip(augmented, first, strict=True))


def test_trajectories_are_handheld_like(scene):
    t, poses = scene_trajectory(scene, 600, seed=3)
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * 30
    assert 0.2 <= speed.mean() <= 0.5 and np.allclose(np.diff(t), 1 / 30)
    angles = np.degrees(np.linalg.norm(se3.log(se3.inverse(poses[:-1]) @ poses[1:])[:, 3:], axis=1)) * 30
    assert angles.mean() > 5  # deg/s: the gaze turns
    assert np.all(poses[:, :3, 3] > 0.3) and np.all(poses[:, :3, 3] < scene.size - 0.3)


def _digest(folder):
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()


def test_synth_command_writes_a_readable_dataset(tmp_path, capsys):
    args = ["synth", str(tmp_path / "a"), "--frames", "6", "--sequences", "4", "--seed", "7", "--size", "40x30"]
    assert main(args) == 0
    assert main(["synth", str(tmp_path / "b")] + args[2:]) == 0
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")  # same seed, same bytes
    train, test = open_dataset(tmp_path / "a", "train"), open_dataset(tmp_path / "a", "test")
    assert len(train) == 3 and len(test) == 1 and len(test[0]) == 6
    assert test[0].read_image(0).shape == (30, 40, 3)
    assert (
        main(
            [
                "synth",
                str(tmp_path / "c"),
                "--frames",
                "3",
                "--sequences",
                "1",
                "--scene",
                "demo",
                "--seed",
                "1",
                "--size",
                "40x30",
            ]
        )
        == 0
    )
    assert main(["synth", str(tmp_path / "d"), "--frames", "3", "--scene", "nope"]) == 1
    capsys.readouterr()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frames=st.integers(2, 1500))
def test_handheld_trajectories_stay_inside_the_room(seed, frames):
    """Every seed and length (seed 606 at 300 frames used to leave the demo room)."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, frames, seed)
    centres = poses[:, :3, 3]
    assert (centres >= WALL_MARGIN - 1e-9).all() and (centres <= np.asarray(scene.size) - WALL_MARGIN + 1e-9).all()


def test_a_demo_trajectory_that_left_the_room_renders():
    """demo_sequence(300, 7005) stopped with "camera centre ... is outside the room"."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 300, int(np.random.default_rng([7005, 0]).integers(2**31)))
    for T in poses[::30]:
        scene.render(T, 16, 12)


def test_a_kinect_like_depth_is_noisy_quantized_and_holed_where_a_sensor_would_be(tmp_path):
    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets import open_dataset
    from vkfpos_filter.datasets.synthetic import Scene, scene_trajectory

    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 2, 4)
    exact = scene.depth(poses[0], 128, 96)
    sensed = scene.sensor_depth(poses[0], 128, 96, np.random.default_rng(1), 1.5e-3)
    seen = sensed > 0
    assert 0.01 < 1 - seen.mean() < 0.2  # holes: edges, grazing views, dropouts
    error = (sensed - exact)[seen]
    expected = 1.5e-3 * exact[seen] ** 2
    assert 0.7 < np.sqrt(np.mean(error**2)) / np.sqrt(np.mean(expected**2)) < 1.3
    assert np.allclose(sensed[seen] * 1000, np.round(sensed[seen] * 1000), atol=1e-3)  # whole millimetres
    assert main(["synth", str(tmp_path / "d"), "--frames", "2", "--sequences", "1", "--size", "64x48",
                 "--depth-noise", "1.5e-3"]) == 0  # fmt: skip
    depth = open_dataset(tmp_path / "d")[0].read_depth(0)
    assert (depth == 0).any() and depth.max() > 0.3
    assert main(["synth", str(tmp_path / "e"), "--depth-noise", "-1"]) == 1


def test_a_real_path_is_placed_in_the_room_with_its_own_motion():
    scene = Scene.demo()
    rng = np.random.default_rng(3)
    tau = np.column_stack((rng.uniform(-0.3, 0.3, (20, 3)), rng.uniform(-0.2, 0.2, (20, 3))))
    path = se3.exp(np.array([5.0, -3.0, 40.0, 0.3, 1.0, -2.0])) @ se3.exp(tau)  # anywhere in its own world
    placed = path_in_scene(scene, path)
    W, D, _ = scene.size
    np.testing.assert_allclose(placed[0][:3, 3], [W / 2, D / 2, 1.4], atol=1e-12)
    np.testing.assert_allclose(se3.inverse(placed[:-1]) @ placed[1:], se3.inverse(path[:-1]) @ path[1:], atol=1e-9)
    far = path.copy()
    far[7] = path[0] @ se3.exp(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]))  # 5 m ahead of its start
    with pytest.raises(InputError, match="the path leaves the 4 x 4 x 2.6 m room at pose 7"):
        path_in_scene(scene, far)


def test_bilinear_textures_are_smooth_where_point_sampling_steps(scene):
    """A bilinearly filtered render is the point-sampled one smoothed: close to it, with smaller steps
    between neighbouring pixels where texels are larger than pixels, and a sub-texel move of the camera
    changes it gradually (point sampling moves whole texel edges)."""
    smooth = Scene(seed=5, textures="bilinear")
    T = _pose(LOOK_X, [0.6, 2.0, 1.3])  # near the x = 0 wall: a texel spans a few pixels
    nearest, bilinear = scene.render(T, 160, 120), smooth.render(T, 160, 120)
    assert np.abs(nearest - bilinear).mean() < 0.03
    steps = [np.abs(np.diff(image, axis=1)).mean() for image in (nearest, bilinear)]
    assert steps[1] < 0.8 * steps[0]
    moved = _pose(LOOK_X, [0.6, 2.0 + 0.002, 1.3])  # an eighth of a texel sideways
    changes = [np.abs(s.render(moved, 160, 120) - s.render(T, 160, 120)).mean() for s in (scene, smooth)]
    assert changes[1] < changes[0]
    with pytest.raises(InputError, match="unknown texture filter 'cubic'"):
        Scene(seed=5, textures="cubic")


def test_synth_records_the_textures(tmp_path, capsys):
    import json

    assert main(["synth", str(tmp_path / "a"), "--frames", "2", "--sequences", "1", "--size", "40x30",
                 "--textures", "bilinear", "--quiet"]) == 0  # fmt: skip
    assert json.loads((tmp_path / "a" / "scene.json").read_text())["textures"] == "bilinear"
    with pytest.raises(SystemExit):
        main(["synth", str(tmp_path / "b"), "--frames", "2", "--size", "40x30", "--textures", "smooth"])
    assert "invalid choice: 'smooth'" in capsys.readouterr().err
