"""ROS bags as sequences (vkfpos_filter.datasets.rosbag, the [ros] extra): ROS 2 bags in MCAP storage and
ROS 1 bags, written here with rosbags' own writers, read frame by frame with their stamps, intrinsics and
distortion, and run as `vkfpos run BAG --image-topic T` runs."""

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="reading ROS bags needs the [ros] extra (pip install -e '.[ros]')")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from vkfpos_filter.cli import main  # noqa: E402
from vkfpos_filter.datasets.rosbag import is_bag, open_bag  # noqa: E402
from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory  # noqa: E402
from vkfpos_filter.errors import InputError  # noqa: E402

SIZE = (64, 48)
K = Scene.opencv_intrinsics(*SIZE)
D = np.array([0.01, -0.002, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def frames():
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 6, 3)
    return list(render_sequence(scene, poses, *SIZE))


def _messages(store, frames, ros1=False):
    """(topic, msgtype, log time ns, message) of the images (BGR for ROS 1, RGB for ROS 2) and one camera."""
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Image, Info = types["sensor_msgs/msg/Image"], types["sensor_msgs/msg/CameraInfo"]
    Roi = types["sensor_msgs/msg/RegionOfInterest"]
    h, w = frames[0].shape[:2]
    out = []
    for k, frame in enumerate(frames):
        stamp = Time(sec=100 + k // 10, nanosec=(k % 10) * 100_000_000)  # 10 Hz from t = 100 s
        header = Header(seq=k, stamp=stamp, frame_id="cam") if ros1 else Header(stamp=stamp, frame_id="cam")
        data = frame[..., ::-1] if ros1 else frame
        image = Image(header=header, height=h, width=w, encoding="bgr8" if ros1 else "rgb8", is_bigendian=0,
                      step=w * 3, data=np.ascontiguousarray(data).reshape(-1))  # fmt: skip
        out.append(("/cam/image", Image.__msgtype__, 5_000_000_000 + k, image))  # log times that are not stamps
    roi = Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    calibration = {"D": D, "K": K.ravel(), "R": np.eye(3).ravel(), "P": np.zeros(12)}
    if not ros1:
        calibration = {key.lower(): value for key, value in calibration.items()}
    info = Info(header=Header(seq=0, stamp=Time(sec=100, nanosec=0), frame_id="cam") if ros1 else
                Header(stamp=Time(sec=100, nanosec=0), frame_id="cam"), height=h, width=w,
                distortion_model="plumb_bob", **calibration, binning_x=0, binning_y=0, roi=roi)  # fmt: skip
    out.append(("/cam/info", Info.__msgtype__, 5_000_000_000, info))
    return out


def _ros2_bag(path, frames):
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, msgtype, t, message in _messages(store, frames):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], t, store.serialize_cdr(message, msgtype))
    return path


def _ros1_bag(path, frames):
    from rosbags.rosbag1 import Writer

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        connections = {}
        for topic, msgtype, t, message in _messages(store, frames, ros1=True):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], t, store.serialize_ros1(message, msgtype))
    return path


@pytest.mark.parametrize("kind", ["ros2-mcap", "ros1"])
def test_a_bag_reads_as_its_frames_with_their_stamps_and_camera(tmp_path, frames, kind):
    path = _ros2_bag(tmp_path / "log", frames) if kind == "ros2-mcap" else _ros1_bag(tmp_path / "log.bag", frames)
    assert is_bag(path) and not is_bag(tmp_path / "missing.txt")
    sequence = open_bag(path, "/cam/image", "/cam/info")
    np.testing.assert_allclose(sequence.timestamps, 100.0 + 0.1 * np.arange(len(frames)), atol=1e-9)
    for k, frame in enumerate(frames):
        assert np.array_equal(sequence.read_image(k), frame)
    np.testing.assert_allclose(sequence.intrinsics, K)
    np.testing.assert_allclose(sequence.distortion, D)
    with pytest.raises(InputError, match="the bag's image topics are /cam/image; name one with --image-topic"):
        open_bag(path)
    with pytest.raises(InputError, match="'/nope' is not one of them"):
        open_bag(path, "/nope")


def test_run_takes_a_bag_and_names_its_image_topics(tmp_path, frames, capsys):
    path = _ros2_bag(tmp_path / "log", frames)
    out = tmp_path / "out.tum"
    assert main(["run", str(path), "--models", "demo", "--image-topic", "/cam/image", "--camera-info-topic",
                 "/cam/info", "--rpr", "geometric", "-o", str(out), "--quiet", "--noise", "fixed"]) == 0  # fmt: skip
    rows = np.loadtxt(out)
    assert rows.shape == (len(frames), 8) and np.allclose(rows[:, 0], 100.0 + 0.1 * np.arange(len(frames)))
    capsys.readouterr()
    assert main(["run", str(path), "--models", "demo", "-o", str(tmp_path / "x.tum")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "image topics are /cam/image; name one with --image-topic" in err[0]


@pytest.mark.parametrize("suffix", [".bag", ".mcap"])
def test_poses_go_out_as_a_bag_of_poses_with_covariance(tmp_path, frames, suffix):
    """`run -o OUT.bag` (ROS 1) and `-o OUT.mcap` (one MCAP file, ROS 2 profile) write one
    PoseWithCovarianceStamped a frame, stamped with its image's time, whose pose is the run's and whose
    covariance is the right-tangent one in the map's fixed axes."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    from vkfpos_filter.data.trajectory_io import read_trajectory
    from vkfpos_filter.lie import se3
    from vkfpos_filter.lie.gaussian import world_covariance

    path = _ros2_bag(tmp_path / "log", frames)
    base = ["run", str(path), "--models", "demo", "--image-topic", "/cam/image", "--quiet", "--noise", "fixed"]
    assert (
        main([*base, "-o", str(tmp_path / "out.npz")]) == 0 and main([*base, "-o", str(tmp_path / f"out{suffix}")]) == 0
    )
    reference = read_trajectory(tmp_path / "out.npz")
    if suffix == ".mcap":
        assert (tmp_path / "out.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n" and b"ros2" in (
            tmp_path / "out.mcap"
        ).read_bytes()[:64]
    with AnyReader([Path(tmp_path / f"out{suffix}")]) as reader:
        messages = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert len(messages) == len(frames) and {m.header.frame_id for m in messages} == {"map"}
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in messages]
    np.testing.assert_allclose(stamps, reference.timestamps, atol=1e-9)
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in messages])
    q = np.array([[m.pose.pose.orientation.w, m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                   m.pose.pose.orientation.z] for m in messages])  # fmt: skip
    np.testing.assert_allclose(se3.from_quaternion(p, q, order="wxyz"), reference.poses, atol=1e-9)
    covariances = np.array([np.asarray(m.pose.covariance).reshape(6, 6) for m in messages])
    np.testing.assert_allclose(covariances, world_covariance(reference.poses, reference.covs), rtol=1e-9, atol=1e-15)


def test_the_world_covariance_turns_the_tangent_with_the_pose():
    """A covariance along the camera's optical axis lies along the world axis the camera looks down."""
    from vkfpos_filter.lie import se3, so3
    from vkfpos_filter.lie.gaussian import world_covariance

    T = se3.from_rotation_translation(so3.exp([0.0, np.pi / 2, 0.0]), np.array([1.0, 2.0, 3.0]))  # z -> world x
    C = np.diag([0.0, 0.0, 4.0, 0.0, 0.0, 1.0])[None]
    W = world_covariance(T[None], C)[0]
    np.testing.assert_allclose(np.diag(W), [4.0, 0.0, 0.0, 1.0, 0.0, 0.0], atol=1e-12)
