"""Dataset layouts built in tmp_path, including the awkward real-world cases."""

import cv2
import numpy as np
import pytest
from _helpers import SHARED_DATA

from vkfpos_filter import FileFormatError, InputError
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import write_trajectory
from vkfpos_filter.datasets import ImageReadError, open_dataset
from vkfpos_filter.lie import se3, so3

SHARED = SHARED_DATA / "7scenes_stats"
needs_shared_data = pytest.mark.skipif(
    not SHARED.is_dir(), reason=f"needs {SHARED}: the shared data beside the repository (CI has it)"
)


def _image(path, value=(10, 20, 30), size=(8, 6)):
    image = np.zeros((size[1], size[0], 3), np.uint8)
    image[:] = value[::-1]  # written as BGR: reads back as RGB `value`
    cv2.imwrite(str(path), image)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return se3.exp(rng.normal(size=(n, 6)))


def _seven_scenes(root, sequences=(1, 2, 3), frames=4, split_names=("TrainSplit.txt", "TestSplit.txt")):
    poses = {}
    for n in sequences:
        folder = root / f"seq-{n:02d}"
        folder.mkdir(parents=True)
        poses[n] = _poses(frames, n)
        for k in range(frames):
            _image(folder / f"frame-{k:06d}.color.png", (n, k, 0))
            np.savetxt(folder / f"frame-{k:06d}.pose.txt", poses[n][k], fmt="%.9e")
    (root / split_names[0]).write_text("# training\nsequence1\nsequence3\n")
    (root / split_names[1]).write_text("sequence2\n\n")
    return poses


def test_seven_scenes_splits_poses_timestamps(tmp_path):
    poses = _seven_scenes(tmp_path)
    every = open_dataset(tmp_path)
    assert [s.name.split("/")[1] for s in every] == ["seq-01", "seq-02", "seq-03"]
    train = open_dataset(tmp_path, "train")
    assert [s.name.split("/")[1] for s in train] == ["seq-01", "seq-03"]
    (test,) = open_dataset(tmp_path, "test")
    assert np.allclose(test.poses, poses[2], atol=1e-8)
    assert np.allclose(test.timestamps, np.arange(4) / 30.0)
    assert tuple(test.read_image(3)[0, 0]) == (2, 3, 0)
    assert len(test.image_paths) == 4


@needs_shared_data
def test_seven_scenes_real_stats_files(tmp_path):
    _seven_scenes(tmp_path, split_names=("train_split.txt", "test_split.txt"))
    for name in ("pose_stats.txt", "stats.txt"):
        (tmp_path / name).write_text((SHARED / "chess" / name).read_text())
    (s,) = open_dataset(tmp_path, "test")
    assert np.allclose(s.stats["translation_mean"], 0) and np.allclose(s.stats["translation_std"], 1)
    assert np.allclose(s.stats["pixel_mean"], [0.5009650708, 0.4413125412, 0.4458285283])
    assert np.allclose(s.stats["pixel_std"], np.sqrt([0.04329720281, 0.05278270384, 0.04760929058]))


def test_seven_scenes_unsorted_names_and_missing_pose(tmp_path):
    folder = tmp_path / "seq-01"
    folder.mkdir()
    for k in (10, 2, 1):  # written out of order, numbers of different widths
        _image(folder / f"frame-{k:06d}.color.png")
        np.savetxt(folder / f"frame-{k:06d}.pose.txt", np.eye(4))
    (s,) = open_dataset(tmp_path)
    assert [p.name for p in s.image_paths] == [
        "frame-000001.color.png",
        "frame-000002.color.png",
        "frame-000010.color.png",
    ]
    assert np.allclose(s.timestamps, np.array([1, 2, 10]) / 30)
    (folder / "frame-000002.pose.txt").unlink()
    with pytest.raises(FileFormatError, match=r"frame-000002.pose.txt: pose file missing"):
        open_dataset(tmp_path)


def test_seven_scenes_bad_split_and_bad_pose(tmp_path):
    _seven_scenes(tmp_path, sequences=(1,))
    (tmp_path / "TestSplit.txt").write_text("sequence7\n")
    with pytest.raises(FileFormatError, match="lists sequence7"):
        open_dataset(tmp_path, "test")
    (tmp_path / "TestSplit.txt").write_text("seq one\n")
    with pytest.raises(FileFormatError, match=r"TestSplit.txt:1: expected a line like 'sequence1'"):
        open_dataset(tmp_path, "test")
    np.savetxt(tmp_path / "seq-01" / "frame-000000.pose.txt", 2 * np.eye(4))
    with pytest.raises(FileFormatError, match="not a rotation"):
        open_dataset(tmp_path)


def test_unreadable_image_names_the_file(tmp_path):
    _seven_scenes(tmp_path, sequences=(1,))
    bad = tmp_path / "seq-01" / "frame-000001.color.png"
    bad.write_bytes(b"not a png")
    (s,) = open_dataset(tmp_path)
    with pytest.raises(ImageReadError, match="frame-000001.color.png: the image does not decode"):
        s.read_image(1)
    assert s.read_image(0).shape == (6, 8, 3)


def test_cambridge_inverse_pose_and_grouping(tmp_path):
    for folder in ("seq2", "seq10"):
        (tmp_path / folder).mkdir()
    R_cw = so3.exp([0.1, -0.4, 0.3])
    c = np.array([10.0, -3.0, 2.0])
    q = so3.to_quaternion(R_cw, order="wxyz")
    lines = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
    entries = [("seq10/frame00002.png", q), ("seq2/frame00010.png", q), ("seq2/frame00002.png", -q)]  # sign flip
    for name, quaternion in entries:
        _image(tmp_path / name)
        lines.append(f"{name} {c[0]} {c[1]} {c[2]} " + " ".join(f"{v:.12f}" for v in quaternion))
    (tmp_path / "dataset_train.txt").write_text("\n".join(lines) + "\n")
    seqs = open_dataset(tmp_path, "train")
    assert [s.name.split("/")[-1] for s in seqs] == ["seq2", "seq10"]
    seq2 = seqs[0]
    assert [p.name for p in seq2.image_paths] == ["frame00002.png", "frame00010.png"]
    assert np.allclose(seq2.timestamps, [2 / 30, 10 / 30])
    for T in seq2.poses:  # T_wc = [R(q)^T | c]: the camera centre is c, and the world maps into the camera by R
        assert np.allclose(T[:3, 3], c) and np.allclose(T[:3, :3], R_cw.T, atol=1e-9)
    with pytest.raises(FileFormatError, match="no dataset_test.txt"):
        open_dataset(tmp_path, "test")


def test_tum_rgbd_association_and_xyzw(tmp_path):
    (tmp_path / "rgb").mkdir()
    times = 1305031102.0 + np.arange(5) * 0.0333
    rows = ["# color images", "# timestamp filename"]
    for t in times[::-1]:  # unsorted
        _image(tmp_path / "rgb" / f"{t:.6f}.png")
        rows.append(f"{t:.6f} rgb/{t:.6f}.png")
    (tmp_path / "rgb.txt").write_text("\n".join(rows) + "\n")
    gt_times = 1305031102.0 + np.arange(0, 0.1, 0.01)  # covers the first three images only
    q_xyzw = np.array([0.1, 0.2, 0.3, 0.9])
    q_xyzw /= np.linalg.norm(q_xyzw)
    gt_lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    gt_lines += [f"{t:.4f} {k} 0 0 " + " ".join(map(str, q_xyzw)) for k, t in enumerate(gt_times)]
    (tmp_path / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    (s,) = open_dataset(tmp_path)
    assert len(s) == 4  # 0, 0.0333, 0.0666, 0.0999 (within 0.02 s of 0.09); 0.1332 has none
    assert np.all(np.diff(s.timestamps) > 0)
    x, y, z, w = q_xyzw
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    assert np.allclose(s.poses[0, :3, :3], R, atol=1e-6)
    assert s.poses[1, 0, 3] == 3.0  # 0.0333 -> nearest ground truth at 0.03


def test_image_folder_with_and_without_poses(tmp_path):
    for k in (3, 1, 2, 10):
        _image(tmp_path / f"img{k}.jpg")
    (s,) = open_dataset(tmp_path)
    assert s.poses is None and [p.name for p in s.image_paths] == ["img1.jpg", "img2.jpg", "img3.jpg", "img10.jpg"]
    T = _poses(4)
    write_trajectory(tmp_path / "poses.txt", Trajectory(np.arange(4) * 0.5, T))
    (s,) = open_dataset(tmp_path)
    assert np.allclose(s.poses, T, atol=1e-8) and np.allclose(s.timestamps, np.arange(4) * 0.5)
    write_trajectory(tmp_path / "other.tum", Trajectory(np.arange(3.0), T[:3]))
    with pytest.raises(FileFormatError, match="3 poses for 4 images"):
        open_dataset(tmp_path, poses=tmp_path / "other.tum")


def test_video_with_poses(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for k in range(6):
        writer.write(np.full((24, 32, 3), 40 * k, np.uint8))
    writer.release()
    (s,) = open_dataset(path)
    assert len(s) == 6 and np.allclose(s.timestamps, np.arange(6) / 10.0)
    assert abs(int(s.read_image(4).mean()) - 160) < 8 and abs(int(s.read_image(1).mean()) - 40) < 8
    write_trajectory(tmp_path / "p.tum", Trajectory(np.arange(6.0), _poses(6)))
    (s,) = open_dataset(path, poses=tmp_path / "p.tum")
    assert s.poses.shape == (6, 4, 4)


def test_unrecognized_inputs(tmp_path):
    with pytest.raises(FileNotFoundError):
        open_dataset(tmp_path / "missing")
    with pytest.raises(FileFormatError, match="not a recognized dataset"):
        open_dataset(tmp_path)
    with pytest.raises(InputError, match="split"):
        open_dataset(tmp_path, "val")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(FileFormatError, match="must be a video"):
        open_dataset(tmp_path / "notes.txt")


def test_tum_rgbd_depth_is_associated_and_scaled_with_the_freiburg_intrinsics(tmp_path):
    import cv2

    from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory

    root = tmp_path / "rgbd_dataset_freiburg1_room"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    scene = Scene.demo()
    t, poses = scene_trajectory(scene, 4, 3)
    for k, image in enumerate(render_sequence(scene, poses, 32, 24)):
        cv2.imwrite(str(root / "rgb" / f"{k}.png"), image[..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{k}.png"), np.round(scene.depth(poses[k], 32, 24) * 5000).astype(np.uint16))
    (root / "rgb.txt").write_text("".join(f"{t[k]:.6f} rgb/{k}.png\n" for k in range(4)))
    (root / "depth.txt").write_text("".join(f"{t[k] + 0.004:.6f} depth/{k}.png\n" for k in (3, 0, 2, 1)))
    sequence = open_dataset(root)[0]
    assert sequence.has_depth and sequence.intrinsics[0, 0] == 517.3
    assert np.allclose(sequence.read_depth(2), scene.depth(poses[2], 32, 24), atol=2e-4)  # 1/5000 m steps
    (root / "depth.txt").write_text(f"{t[0]:.6f} depth/0.png\n")  # most frames without depth: none
    assert not open_dataset(root)[0].has_depth
