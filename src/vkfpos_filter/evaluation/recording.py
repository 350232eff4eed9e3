"""Rerun recordings of a run: images, poses, covariance ellipsoids, errors and the filter's tests over time.

A :class:`Recorder` writes a Rerun recording (``rerun-sdk``, the ``[viewer]`` extra; recordings are read by
the Rerun release they were written with, :data:`RERUN_RELEASES`) to an ``.rrd`` file, or streams it to a
viewer at a URL. A file sends nothing anywhere, and nothing of the user's Rerun configuration is touched.
On the ``frame`` timeline (and ``time``, the sequence's seconds) it holds:

=================================  ================  ==================================================
entity                             archetype         what
=================================  ================  ==================================================
``world/<method>``                 Transform3D       each method's pose T_wc (keys of :mod:`.methods`,
                                                     and ``ground_truth``)
``world/<method>/frustum``         Pinhole           a small frustum in the method's colour (static)
``world/<method>/covariance``      Ellipsoids3D      the EKF's and the smoother's 2-sigma position
                                                     ellipsoid (in the camera frame: the translation
                                                     block of the right-tangent covariance)
``world/paths/<method>``           LineStrips3D      each method's whole path (static)
``world/ekf/camera``               Pinhole           the camera with the sequence's intrinsics (static)
``world/ekf/camera/image``         EncodedImage      the frame, downscaled, JPEG
``world/ekf/camera/image/tracks``  LineStrips2D      the geometric RPR's inlier tracks into the frame
``errors/translation/<method>``    Scalars           translation error (m) against the ground truth
``errors/rotation/<method>``       Scalars           rotation error (deg)
``consistency/nis``, ``/gate``     Scalars           the EKF's NIS and the gate's bound
``consistency/nees/<method>``      Scalars           NEES against the ground truth
``consistency/apr_accepted``       Scalars           1 where the gate kept the frame's APR, 0 where not
=================================  ================  ==================================================

and a blueprint that lays them out: the 3D view, the camera's image, and the time series.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from .._files import as_path
from ..errors import InputError
from ..lie import so3
from .labels import colour
from .metrics import nees, rotation_errors, translation_errors

if TYPE_CHECKING:
    from pathlib import Path
    from types import ModuleType

    from .._typing import ArrayLike, PathLike
    from ..data.estimate import Estimate
    from ..data.trajectory import Trajectory
    from ..datasets import Sequence

__all__ = ["Recorder", "record_sequence", "require_rerun", "is_url", "VIEWER_EXTRA", "RERUN_RELEASES"]

#: What to install for recordings.
VIEWER_EXTRA = "pip install 'vkfpos-filter[viewer]'"
#: The Rerun SDK releases the ``[viewer]`` extra takes; a recording is read by the release that wrote it.
RERUN_RELEASES = ">=0.47,<0.48"
#: Width (pixels) images are downscaled to in a recording.
IMAGE_WIDTH = 160
#: Frustum depth (m) of each method's pose.
FRUSTUM_DEPTH = 0.05
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def require_rerun(use: str = "recording a run") -> ModuleType:
    """The ``rerun`` module, or an InputError saying what ``use`` needs it and naming the extra to install."""
    try:
        import rerun
    except ImportError:
        raise InputError(f"{use} needs the Rerun SDK: {VIEWER_EXTRA} (rerun-sdk{RERUN_RELEASES})") from None
    return rerun


def is_url(target: str) -> bool:
    """Whether ``target`` names a running viewer (rerun+http://host:port/relay) rather than a file."""
    return str(target).startswith(_URL_SCHEMES)


def _rgb(key: str, index: int = 0, alpha: int | None = None) -> list[int]:
    return list(colour(key, index)) + ([] if alpha is None else [alpha])


def _ellipsoids(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-sigma half sizes (N, 3) and rotations (N, 4, quaternion x, y, z, w) of the position blocks."""
    values, vectors = np.linalg.eigh(covs[:, :3, :3])
    vectors[:, :, 2] *= np.sign(np.linalg.det(vectors))[:, None]  # proper rotations
    return 2.0 * np.sqrt(np.clip(values, 0.0, None)), so3.to_quaternion(vectors, order="xyzw")


class Recorder:
    """A Rerun recording (see the module notes): to an ``.rrd`` file or, given a URL, to a running viewer.

    Parameters
    ----------
    target : path or str
        The ``.rrd`` file to write, or a viewer's URL (``rerun+http://127.0.0.1:9876/relay``, where
        ``rerun`` listens by default).
    application_id : str
        The recording's application (the viewer groups recordings by it).
    """

    def __init__(self, target: PathLike | str, *, application_id: str = "vkfpos_filter") -> None:
        self._rr = rr = require_rerun()
        self.target: str | Path = str(target) if is_url(str(target)) else as_path(target, "target")
        self._stream = rr.RecordingStream(application_id)
        if isinstance(self.target, str):
            self._stream.connect_grpc(url=self.target)
        elif not self.target.parent.is_dir():
            raise InputError(f"{target}: the folder {self.target.parent} does not exist")
        else:
            self._stream.save(str(self.target))
        self._stream.send_blueprint(self._blueprint())
        self._frustums: set[str] = set()

    def _blueprint(self):
        import rerun.blueprint as rrb

        series = [rrb.TimeSeriesView(name="translation error (m)", origin="/errors/translation"),
                  rrb.TimeSeriesView(name="rotation error (deg)", origin="/errors/rotation"),
                  rrb.TimeSeriesView(name="NIS, NEES, APR kept", origin="/consistency")]  # fmt: skip
        camera = rrb.Spatial2DView(name="camera", origin="/world/ekf/camera")
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(name="poses", origin="/world"), rrb.Vertical(camera, *series), column_shares=[3, 2]
            ),  # fmt: skip
            collapse_panels=True,
        )

    def close(self) -> None:
        """Write out what is buffered (a file is complete after this); an InputError where no viewer
        answered at the URL."""
        try:
            self._stream.flush()
        except RuntimeError as error:
            why = f"no Rerun viewer answered there (start one with `rerun`): {error}"
            raise InputError(f"{self.target}: {why}") from None
        finally:
            self._stream.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # the parts, for a whole sequence at once

    def _times(self, frames: np.ndarray, timestamps: np.ndarray) -> list:
        rr = self._rr
        return [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("time", duration=timestamps)]

    def camera(self, K: ArrayLike, size: tuple[int, int], key: str = "ekf") -> None:
        """The camera of intrinsics K (3, 3) and image size (width, height), under ``key``'s pose: the image
        plane of the recorded frames (downscaled as they are)."""
        scale = min(1.0, IMAGE_WIDTH / size[0])
        K = np.asarray(K, float) * np.array([[scale], [scale], [1.0]])
        width, height = round(size[0] * scale), round(size[1] * scale)
        self._stream.log(f"world/{key}/camera", self._rr.Pinhole(image_from_camera=K, width=width, height=height,
                         image_plane_distance=2 * FRUSTUM_DEPTH, color=_rgb(key)), static=True)  # fmt: skip

    def trajectory(
        self, key: str, trajectory: Trajectory, index: int = 0, truth: Trajectory | None = None, *,
        frames: ArrayLike | None = None, start: float | None = None,
    ) -> None:  # fmt: skip
        """A method's poses, path, frustum, covariance ellipsoids (the EKF's and the smoother's) and, against
        ``truth`` on the same frames, its errors and NEES. ``frames``: the frame index of each pose (default
        0, 1, ...); ``start``: the timestamp of time 0 (default the first pose's); ``index``: the method's
        place, for the colour of a name that is not a method key."""
        rr = self._rr
        frames = np.arange(len(trajectory)) if frames is None else np.asarray(frames)
        start = trajectory.timestamps[0] if start is None else start
        times = self._times(frames, trajectory.timestamps - start)
        T = trajectory.poses
        poses = rr.Transform3D.columns(translation=T[:, :3, 3], mat3x3=T[:, :3, :3])
        self._stream.send_columns(f"world/{key}", indexes=times, columns=poses)
        self._stream.log(f"world/{key}/frustum", rr.Pinhole(focal_length=1.0, width=1.6, height=1.2,
                         image_plane_distance=FRUSTUM_DEPTH, color=_rgb(key, index)), static=True)  # fmt: skip
        self._stream.log(f"world/paths/{key}", rr.LineStrips3D([T[:, :3, 3]], colors=[_rgb(key, index)]), static=True)
        if trajectory.covs is not None and key.startswith(("ekf", "smoother")):
            sizes, quaternions = _ellipsoids(np.asarray(trajectory.covs))
            fill = np.tile(_rgb(key, index, 70), (len(frames), 1)).astype(np.uint8)
            self._stream.send_columns(f"world/{key}/covariance", indexes=times, columns=rr.Ellipsoids3D.columns(
                half_sizes=sizes, quaternions=quaternions, colors=fill))  # fmt: skip
        if truth is not None and key != "ground_truth":
            self._series(f"errors/translation/{key}", times, translation_errors(T, truth.poses), key, index)
            self._series(f"errors/rotation/{key}", times, rotation_errors(T, truth.poses), key, index)
            if trajectory.covs is not None:
                self._series(f"consistency/nees/{key}", times, nees(T, trajectory.covs, truth.poses), key, index)

    def filter_tests(self, trajectory: Trajectory, threshold: float | None) -> None:
        """The EKF's NIS where it tried an update, the gate's bound, and which APRs the gate kept."""
        frames, seconds = np.arange(len(trajectory)), trajectory.timestamps - trajectory.timestamps[0]
        times = self._times(frames, seconds)
        if trajectory.nis is not None:
            tried = np.isfinite(trajectory.nis)
            self._series("consistency/nis", self._times(frames[tried], seconds[tried]), trajectory.nis[tried], "ekf")
            if threshold is not None and np.isfinite(threshold):
                self._series("consistency/gate", times, np.full(len(frames), threshold), "ground_truth")
        if trajectory.accepted is not None:
            self._series("consistency/apr_accepted", times, trajectory.accepted.astype(float), "single_shot")

    def _series(self, path, times, values, key, index=0):
        rr = self._rr
        self._stream.log(path, rr.SeriesLines(colors=[_rgb(key, index)], names=path.split("/")[-1]), static=True)
        self._stream.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))

    def image(self, k: int, timestamp: float, rgb: np.ndarray, key: str = "ekf") -> None:
        """Frame k's RGB image (H, W, 3), downscaled and JPEG-encoded, on ``key``'s camera."""
        self._at(k, timestamp)
        height, width = rgb.shape[:2]
        scale = min(1.0, IMAGE_WIDTH / width)
        small = cv2.resize(rgb, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        self._stream.log(f"world/{key}/camera/image",
                         self._rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))  # fmt: skip

    def tracks(self, k: int, timestamp: float, tracks: np.ndarray, width: int, key: str = "ekf") -> None:
        """The inlier tracks (n, 2, 2) from frame k - 1 into frame k (pixels of an image ``width`` wide)."""
        self._at(k, timestamp)
        scale = min(1.0, IMAGE_WIDTH / width)
        strips = self._rr.LineStrips2D(np.asarray(tracks) * scale, colors=[_rgb("rpr_only_geometric")])
        self._stream.log(f"world/{key}/camera/image/tracks", strips)

    def _at(self, k, timestamp):
        self._stream.set_time("frame", sequence=int(k))
        self._stream.set_time("time", duration=float(timestamp))

    # one frame at a time (a live loop)

    def step(self, estimate: Estimate, image: np.ndarray | None = None, *, start: float = 0.0,
             threshold: float | None = None, key: str = "ekf") -> None:  # fmt: skip
        """One :class:`~vkfpos_filter.data.estimate.Estimate` (and its frame's image): pose, ellipsoid, NIS and
        whether the APR was kept, at its frame; ``start``: the first frame's timestamp."""
        rr, T = self._rr, np.asarray(estimate.pose)
        self._at(estimate.index, estimate.timestamp - start)
        if key not in self._frustums:
            self._frustums.add(key)
            self._stream.log(f"world/{key}/frustum", rr.Pinhole(focal_length=1.0, width=1.6, height=1.2,
                             image_plane_distance=FRUSTUM_DEPTH, color=_rgb(key)), static=True)  # fmt: skip
        self._stream.log(f"world/{key}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        sizes, quaternions = _ellipsoids(np.asarray(estimate.cov)[None])
        self._stream.log(f"world/{key}/covariance", rr.Ellipsoids3D(half_sizes=sizes, quaternions=quaternions,
                         colors=[_rgb(key, 0, 70)]))  # fmt: skip
        if np.isfinite(estimate.nis):
            self._stream.log("consistency/nis", rr.Scalars(float(estimate.nis)))
        if threshold is not None:
            self._stream.log("consistency/gate", rr.Scalars(float(threshold)))
        self._stream.log("consistency/apr_accepted", rr.Scalars(float(estimate.accepted)))
        if image is not None:
            self.image(estimate.index, estimate.timestamp - start, image, key)
        lagged = getattr(estimate, "lagged", None)
        if lagged is not None:
            self._at(lagged.index, lagged.timestamp - start)
            L = np.asarray(lagged.pose)
            self._stream.log("world/smoother", rr.Transform3D(translation=L[:3, 3], mat3x3=L[:3, :3]))


def record_sequence(
    recorder: Recorder, trajectories: dict[str, Trajectory], *, truth: Trajectory | None = None,
    sequence: Sequence | None = None, threshold: float | None = None, every: int = 1,
) -> None:  # fmt: skip
    """A run over one sequence: each method's :meth:`Recorder.trajectory` (keys of :mod:`.methods`), the
    ground truth, the EKF's tests, and, with the ``sequence``, every ``every``-th frame's image on the
    camera of its intrinsics."""
    if every < 1:
        raise InputError(f"`every` must be >= 1, got {every}")
    if truth is not None:
        recorder.trajectory("ground_truth", truth)
    for index, (key, trajectory) in enumerate(trajectories.items()):
        recorder.trajectory(key, trajectory, index, truth)
    if "ekf" in trajectories:
        recorder.filter_tests(trajectories["ekf"], threshold)
    if sequence is not None:
        first = sequence.read_image(0)
        if sequence.intrinsics is not None:
            recorder.camera(sequence.intrinsics, (first.shape[1], first.shape[0]))
        t0 = sequence.timestamps[0]
        for k in range(0, len(sequence), every):
            recorder.image(k, sequence.timestamps[k] - t0, first if k == 0 else sequence.read_image(k))
