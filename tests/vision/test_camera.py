"""The camera's calibration (vkfpos_filter.vision.camera) and the geometric RPR on distorted images: calibration files
read with their distortion (or refused in one line), distorted pixels and depth taken back to the pinhole,
and the motion of a distorted RGB-D pair or one camera's pair recovered as from undistorted images."""

import cv2
import numpy as np
import pytest

from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory
from vkfpos_filter.errors import InputError
from vkfpos_filter.lie import se3, so3
from vkfpos_filter.vision.camera import Camera, read_calibration, undistort_depth, undistort_pixels
from vkfpos_filter.vision.monocular import monocular_motion
from vkfpos_filter.vision.odometry import rgbd_motion

SIZE = (160, 120)
K = Scene.opencv_intrinsics(*SIZE)
DISTORTION = np.array([-0.25, 0.08, 0.001, -0.0005, 0.0])  # barrel, as a wide webcam's


def _distorted(image, interpolation):
    """The image a lens with DISTORTION would take of the pinhole image (each distorted pixel samples the
    pinhole image where the pinhole sees it)."""
    h, w = image.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pinhole = undistort_pixels(np.column_stack((u.ravel(), v.ravel())), K, DISTORTION).reshape(h, w, 2)
    maps = pinhole.astype(np.float32)
    return cv2.remap(image, maps[..., 0], maps[..., 1], interpolation, borderMode=cv2.BORDER_CONSTANT)


@pytest.fixture(scope="module")
def pairs():
    """Ten pinhole pairs of the demo room at 160x120 and their distorted twins, with the true motions."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 11, 71)
    images = list(render_sequence(scene, poses, *SIZE))
    depths = [scene.depth(T, *SIZE) for T in poses]
    distorted = [_distorted(i, cv2.INTER_LINEAR) for i in images]
    distorted_depths = [_distorted(d, cv2.INTER_NEAREST) for d in depths]
    truth = se3.inverse(poses[:-1]) @ poses[1:]
    return images, depths, distorted, distorted_depths, truth


def _error(motion, T):
    e = se3.log(se3.inverse(T) @ se3.from_pose_vector(motion.pose))
    return np.linalg.norm(e[:3]), np.degrees(np.linalg.norm(e[3:]))


def test_calibration_files_are_read_with_their_distortion(tmp_path):
    def write(name, coefficients):
        storage = cv2.FileStorage(str(tmp_path / name), cv2.FILE_STORAGE_WRITE)
        storage.write("camera_matrix", K)
        storage.write("distortion_coefficients", np.asarray(coefficients, dtype=float))
        storage.release()
        return str(tmp_path / name)

    camera = read_calibration(write("lens.yaml", DISTORTION))
    np.testing.assert_allclose(camera.K, K)
    np.testing.assert_allclose(camera.distortion, DISTORTION)
    assert read_calibration(write("pinhole.yaml", np.zeros(5))).distortion is None
    numbers = read_calibration("100,101,50,40")
    assert isinstance(numbers, Camera) and numbers.distortion is None and numbers.K[0, 2] == 50
    with pytest.raises(InputError, match="4, 5, 8, 12 or 14 finite numbers"):
        read_calibration(write("bad.yaml", [0.1, 0.2, 0.3]))
    with pytest.raises(InputError, match="fx,fy,cx,cy"):
        read_calibration("1,2,3")


def test_undistorting_inverts_the_lens():
    rng = np.random.default_rng(2)
    pinhole = rng.uniform([20, 15], [140, 105], (50, 2))
    normalized = np.column_stack((pinhole, np.ones(50))) @ np.linalg.inv(K).T
    distorted = cv2.projectPoints(normalized, np.zeros(3), np.zeros(3), K, DISTORTION)[0].reshape(-1, 2)
    np.testing.assert_allclose(undistort_pixels(distorted, K, DISTORTION), pinhole, atol=1e-3)
    assert undistort_pixels(distorted, K, None) is distorted  # undistorted images: unchanged
    depth = np.full((120, 160), 2.0, np.float32)
    depth[:, 80:] = 1.0  # a depth edge
    resampled = undistort_depth(depth, K, DISTORTION)
    assert resampled.shape == depth.shape and (resampled > 0).mean() > 0.8
    np.testing.assert_allclose(resampled[resampled > 1.5], 2.0, rtol=1e-5)  # no depth made up across the edge
    np.testing.assert_allclose(resampled[(resampled > 0) & (resampled < 1.5)], 1.0, rtol=1e-5)


def test_a_distorted_rgbd_pair_gives_the_pinhole_motion(pairs):
    images, depths, distorted, distorted_depths, truth = pairs
    taken, ignored = [], []
    for k in range(len(truth)):
        args = (distorted[k], distorted_depths[k], distorted[k + 1], K)
        taken.append(_error(rgbd_motion(*args, depth_j=distorted_depths[k + 1], distortion=DISTORTION), truth[k]))
        ignored.append(_error(rgbd_motion(*args, depth_j=distorted_depths[k + 1]), truth[k]))
    taken, ignored = (np.sqrt(np.mean(np.square(x), axis=0)) for x in (taken, ignored))
    assert taken[0] < 0.003 and taken[1] < 0.1  # m, deg (the pinhole pairs: 0.6 mm, 0.04 deg)
    assert ignored[0] > 2 * taken[0]  # the lens left in costs


def test_a_distorted_monocular_pair_gives_the_pinhole_rotation(pairs):
    _, _, distorted, _, truth = pairs
    errors = []
    for k in range(len(truth)):
        motion = monocular_motion(distorted[k], distorted[k + 1], K, dt=1 / 30, distortion=DISTORTION)
        errors.append(np.degrees(np.linalg.norm(so3.log(truth[k][:3, :3].T @ so3.exp(motion.pose[3:])))))
    assert np.sqrt(np.mean(np.square(errors))) < 0.5


def test_calibration_files_that_opencv_cannot_parse_or_plain_yaml(tmp_path):
    """An empty or random file is one line naming it; plain YAML {rows, cols, data} (and a plain list of
    coefficients) is read as OpenCV's own matrices are; a missing file is said to be missing."""
    (tmp_path / "empty.yaml").write_bytes(b"")
    (tmp_path / "random.yaml").write_bytes(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8).tobytes())
    for name in ("empty.yaml", "random.yaml"):
        with pytest.raises(InputError, match=f"{name}: not a calibration file OpenCV can parse"):
            read_calibration(str(tmp_path / name))
    rows = ", ".join(f"{x:.10g}" for x in K.ravel())
    (tmp_path / "plain.yaml").write_text(f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{rows}]\n"
                                         "D: [-0.25, 0.08, 0.001, -0.0005, 0.0]\n")  # fmt: skip
    camera = read_calibration(str(tmp_path / "plain.yaml"))
    np.testing.assert_allclose(camera.K, K)
    np.testing.assert_allclose(camera.distortion, DISTORTION)
    with pytest.raises(InputError, match="no such calibration file"):
        read_calibration(str(tmp_path / "missing.yaml"))


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("-115.2,115.2,64,47.5", "the focal length must be positive"),
        ("115.2,nan,64,47.5", "the focal length must be positive"),
        ("115.2,115.2,nan,47.5", "the principal point must be finite"),
        ("115.2,115.2,64", "expected four numbers fx,fy,cx,cy, got 3"),
    ],
)
def test_intrinsics_name_what_is_wrong(value, message):
    with pytest.raises(InputError, match=message):
        read_calibration(value)


def test_the_geometry_api_checks_its_arguments(pairs):
    """A 2x3 K, a focal length below zero, a principal point outside the image, float images, a pair of two
    sizes and a dt that is not a positive number are InputErrors naming the argument; grey and RGBA are
    converted."""
    images, depths, *_ = pairs
    a, b = images[0], images[1]
    outside = K.copy()
    outside[0, 2] = -500.0
    cases = [
        (lambda: monocular_motion(a, b, K[:2], dt=0.1), "K: the camera matrix must be 3x3"),
        (lambda: rgbd_motion(a, depths[0], b, np.diag([-1.0, 1.0, 1.0])), "K: the focal length"),
        (lambda: monocular_motion(a, b, outside, dt=0.1), r"principal point \(-500, 59.5\) lies outside the 160x120"),
        (lambda: monocular_motion(a / 255.0, b, K, dt=0.1), "`image_i` must be RGB or grey uint8, got dtype float64"),
        (lambda: monocular_motion(a, b[:60], K, dt=0.1), "`image_j` is 160x60 and `image_i` 160x120"),
        (lambda: monocular_motion(a, b, K, dt=0.0), "`dt` must be positive and finite"),
        (lambda: monocular_motion(a, b, K, dt=float("nan")), "`dt` must be positive and finite"),
        (lambda: monocular_motion(a, b, K, dt=-0.1), "`dt` must be positive and finite"),
    ]
    for call, message in cases:
        with pytest.raises(InputError, match=message):
            call()
    grey, rgba = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY), np.dstack((b, np.full(b.shape[:2], 255, np.uint8)))
    reference = monocular_motion(a, b, K, dt=1 / 30).pose
    for converted in (grey, rgba):
        np.testing.assert_allclose(monocular_motion(a, converted, K, dt=1 / 30).pose, reference, atol=1e-9)
