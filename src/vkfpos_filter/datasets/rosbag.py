"""A robot's log as a sequence: ROS 1 ``.bag`` files, ROS 2 bag folders (``.db3`` or ``.mcap``) and single
``.mcap`` files, read through rosbags' ``AnyReader`` (the ``[ros]`` extra; no ROS install needed).

A frame is a message of the image topic (``sensor_msgs/Image`` in ``rgb8``, ``bgr8``, ``rgba8``,
``bgra8`` or ``mono8``, or ``sensor_msgs/CompressedImage``), stamped by its ``header.stamp`` (the log
time where the stamp is zero), in stamp order. A ``sensor_msgs/CameraInfo`` topic gives the
intrinsics and the lens distortion (ROS 1's ``K`` and ``D``, ROS 2's ``k`` and ``d``; the ``plumb_bob``
and ``rational_polynomial`` models are OpenCV's coefficients) of the geometric RPR.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import FileFormatError, InputError
from ._sequence import Sequence

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = ["is_bag", "open_bag", "image_topics", "ROS_EXTRA", "IMAGE_TYPES"]

#: How to install the bag reader.
ROS_EXTRA = "pip install 'vkfpos_filter[ros]'"
#: The image messages a bag's frames can be.
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
#: Raw encodings read, and the OpenCV conversion of each to RGB.
ENCODINGS = {"rgb8": None, "bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB,
             "mono8": cv2.COLOR_GRAY2RGB}  # fmt: skip


def is_bag(path: PathLike) -> bool:
    """Whether ``path`` is a ROS 1 ``.bag``, a single ``.mcap`` file or a ROS 2 bag folder (its
    ``metadata.yaml``)."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in (".bag", ".mcap")


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError(f"reading a ROS bag needs rosbags: {ROS_EXTRA}") from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _reader(path):
    AnyReader, typestore = _rosbags()
    try:
        return AnyReader([Path(path)], default_typestore=typestore)
    except Exception as error:  # rosbags raises its own error types for each format
        raise FileFormatError(f"{path}: not a bag rosbags can read ({error})") from error


def image_topics(path: PathLike) -> dict[str, str]:
    """The bag's image topics: topic -> message type."""
    with _reader(path) as reader:
        return {c.topic: c.msgtype for c in reader.connections if c.msgtype in IMAGE_TYPES}


def _stamp(message, log_time):
    stamp = message.header.stamp
    seconds = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
    return seconds if seconds > 0 else 1e-9 * float(log_time)


def _decoded(message, msgtype, where):
    """One image message as RGB uint8 (H, W, 3)."""
    if msgtype.endswith("CompressedImage"):
        image = cv2.imdecode(np.asarray(message.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise FileFormatError(f"{where}: the compressed image does not decode ({message.format!r})")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    encoding = message.encoding.lower()
    if encoding not in ENCODINGS:
        raise FileFormatError(f"{where}: image encoding {message.encoding!r}; read are {', '.join(ENCODINGS)}")
    channels = 1 if encoding == "mono8" else 4 if encoding.endswith("a8") else 3
    rows = np.asarray(message.data, dtype=np.uint8).reshape(message.height, message.step)
    image = np.ascontiguousarray(rows[:, : message.width * channels].reshape(message.height, message.width, channels))
    conversion = ENCODINGS[encoding]
    return image if conversion is None else cv2.cvtColor(image[..., 0] if channels == 1 else image, conversion)


def _camera(message, where):
    """K (3, 3) and the distortion coefficients (or None) of a CameraInfo message (ROS 1 or 2 names); the
    geometric RPR checks them for sense (:class:`vkfpos_filter.vision.odometry.FrameOdometry`)."""
    matrix = np.asarray(message.k if hasattr(message, "k") else message.K, dtype=float)
    if matrix.size != 9:
        raise FileFormatError(f"{where}: K has {matrix.size} values, expected 9 (row-major 3x3)")
    coefficients = np.asarray(message.d if hasattr(message, "d") else message.D, dtype=float)
    model = str(message.distortion_model)
    if coefficients.size == 0 or not np.any(coefficients):
        return matrix.reshape(3, 3), None
    if model not in ("plumb_bob", "rational_polynomial"):
        raise FileFormatError(f"{where}: distortion model {model!r}; read are plumb_bob and rational_polynomial")
    return matrix.reshape(3, 3), coefficients


def open_bag(path: PathLike, image_topic: str | None = None, camera_info_topic: str | None = None) -> Sequence:
    """The frames of one image topic of a bag as a :class:`Sequence` (no ground truth), with the intrinsics
    and distortion of ``camera_info_topic`` where given.

    Raises
    ------
    InputError
        Without ``image_topic`` (naming the bag's image topics), or where a topic is not in the bag.
    FileFormatError
        Where a message cannot be read as an image or a camera.
    """
    path = Path(path)
    with _reader(path) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        images = sorted(t for t, m in topics.items() if m in IMAGE_TYPES)
        listed = ", ".join(images) if images else "none"
        if image_topic is None or topics.get(image_topic) not in IMAGE_TYPES:
            said = "name one with --image-topic" if image_topic is None else f"{image_topic!r} is not one of them"
            raise InputError(f"{path}: the bag's image topics are {listed}; {said}")
        if camera_info_topic is not None and topics.get(camera_info_topic) != CAMERA_INFO:
            raise InputError(f"{path}: {camera_info_topic!r} is not a sensor_msgs/CameraInfo topic of the bag")
        frames = []
        for connection, log_time, raw in reader.messages([c for c in reader.connections if c.topic == image_topic]):
            message = reader.deserialize(raw, connection.msgtype)
            frames.append((_stamp(message, log_time), message, connection.msgtype))
        camera = None
        if camera_info_topic is not None:
            for connection, _, raw in reader.messages([c for c in reader.connections if c.topic == camera_info_topic]):
                camera = _camera(reader.deserialize(raw, connection.msgtype), f"{path} ({camera_info_topic})")
                break
    if not frames:
        raise InputError(f"{path}: no message on {image_topic}")
    frames.sort(key=lambda frame: frame[0])
    timestamps = np.array([frame[0] for frame in frames])
    repeated = np.flatnonzero(np.diff(timestamps) <= 0)
    if repeated.size:
        raise FileFormatError(f"{path}: {image_topic} message {int(repeated[0]) + 1} has the stamp of the one before")

    def read(i):
        return _decoded(frames[i][1], frames[i][2], f"{path} ({image_topic}, message {i})")

    K, distortion = camera if camera is not None else (None, None)
    name = path.stem if path.is_file() else path.name
    return Sequence(name, timestamps, None, None, _reader=read, intrinsics=K, distortion=distortion)
