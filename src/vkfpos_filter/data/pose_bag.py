"""Trajectories out as a ROS 1 bag or a ROS 2 MCAP file: one ``geometry_msgs/PoseWithCovarianceStamped`` a
frame, for RViz, Foxglove, evo and rosbags (the ``[ros]`` extra).

Each message is stamped with its frame's time (the image's stamp, not the clock), in ``frame_id``
(the map), with the pose T_wc (position, then the orientation as a quaternion) and, where the trajectory
has covariances, their world-frame form (:func:`vkfpos_filter.lie.gaussian.world_covariance`: the
position, then the rotations about the map's fixed x, y and z axes, as ROS orders them); without, the
covariance's first element is -1, ROS's "unknown".
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._files import atomic_open
from ..errors import InputError
from ..lie import se3
from ..lie.gaussian import world_covariance

if TYPE_CHECKING:
    from .._typing import PathLike
    from .trajectory import Trajectory

__all__ = ["write_pose_bag", "POSE_TOPIC", "MAP_FRAME"]

#: The topic and the frame the poses are written on and in.
POSE_TOPIC, MAP_FRAME = "/vkfpos/pose", "map"
MSGTYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"


def write_pose_bag(
    path: PathLike, trajectory: Trajectory, *, topic: str = POSE_TOPIC, frame_id: str = MAP_FRAME
) -> None:  # fmt: skip
    """Write ``trajectory`` to ``path`` (atomically, as every output), one PoseWithCovarianceStamped a frame
    on ``topic``: a ROS 1 bag, or where ``path`` ends in ``.mcap`` a single MCAP file of the ROS 2 profile
    (what rosbags' ``AnyReader``, evo and Foxglove read)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError(f"{path}: writing a ROS bag needs rosbags: pip install 'vkfpos_filter[ros]'") from None
    ros2 = Path(path).suffix.lower() == ".mcap"
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    serialize = store.serialize_cdr if ros2 else store.serialize_ros1
    with tempfile.TemporaryDirectory() as scratch:
        target = Path(scratch) / "poses"
        with _writer(target, ros2) as writer:
            connection = writer.add_connection(topic, MSGTYPE, typestore=store)
            for ns, message in _messages(store, trajectory, frame_id, ros2):
                writer.write(connection, ns, serialize(message, MSGTYPE))
        written = next(target.glob("*.mcap")) if ros2 else target
        with atomic_open(path, "wb") as file:
            file.write(written.read_bytes())


def _writer(target, ros2):
    """rosbags' writer of a ROS 2 bag in MCAP storage (a folder; its .mcap file is the output) or a ROS 1 bag."""
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        return Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
    from rosbags.rosbag1 import Writer as Writer1

    return Writer1(target)


def _messages(store, trajectory, frame_id, ros2):
    """(log time ns, PoseWithCovarianceStamped) of each frame, in the typestore's types."""
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Pose, Point, Quaternion = types["geometry_msgs/msg/Pose"], types["geometry_msgs/msg/Point"], types[
        "geometry_msgs/msg/Quaternion"]  # fmt: skip
    Stamped, WithCovariance = types[MSGTYPE], types["geometry_msgs/msg/PoseWithCovariance"]
    position, q = se3.to_quaternion(trajectory.poses, order="xyzw")
    if trajectory.covs is not None:
        covariances = world_covariance(trajectory.poses, trajectory.covs).reshape(len(trajectory), 36)
    else:
        covariances = np.zeros((len(trajectory), 36))
        covariances[:, 0] = -1.0
    for k, ns in enumerate(np.round(np.asarray(trajectory.timestamps) * 1e9).astype(np.int64)):
        stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        header = Header(stamp=stamp, frame_id=frame_id) if ros2 else Header(seq=k, stamp=stamp, frame_id=frame_id)
        pose = Pose(position=Point(*map(float, position[k])), orientation=Quaternion(*map(float, q[k])))
        yield int(ns), Stamped(header=header, pose=WithCovariance(pose=pose, covariance=covariances[k]))
