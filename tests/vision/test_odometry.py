"""The geometric RPR (vkfpos_filter.vision.odometry) on rendered pairs of known motion: accurate with exact and noisy
depth, missing (never made up) where geometry cannot answer, refusing depth of the wrong size, and
consistent (its covariance's NEES by Monte Carlo over many pairs)."""

import dataclasses

import numpy as np
import pytest

from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory
from vkfpos_filter.errors import InputError
from vkfpos_filter.lie import se3
from vkfpos_filter.lie.gaussian import tangent_covariance
from vkfpos_filter.vision.odometry import geometric_rpr, rgbd_motion
from vkfpos_filter.workflows.demo import demo_sequence


@pytest.fixture(scope="module")
def pairs():
    """Consecutive rendered frames of the demo room at 128x96 (seed 41: not one the odometry was tuned on),
    their exact depth, the true motions and the intrinsics."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 41, 41)
    images = list(render_sequence(scene, poses, 128, 96))
    depths = [scene.depth(T, 128, 96) for T in poses]
    truth = se3.inverse(poses[:-1]) @ poses[1:]
    return images, depths, truth, Scene.opencv_intrinsics(128, 96)


def _errors(motion, true):
    e = se3.log(se3.inverse(true) @ se3.from_pose_vector(motion.pose))
    return np.linalg.norm(e[:3]), np.degrees(np.linalg.norm(e[3:])), e, tangent_covariance(motion.pose, motion.cov)


def test_exact_depth_recovers_the_motion_to_a_millimetre(pairs):
    images, depths, truth, K = pairs
    motions = [rgbd_motion(images[k], depths[k], images[k + 1], K, depth_j=depths[k + 1]) for k in range(len(truth))]
    assert all(m.valid for m in motions) and min(m.inliers for m in motions) >= 15
    errors = np.array([_errors(m, T)[:2] for m, T in zip(motions, truth, strict=True)])
    rms_t, rms_r = np.sqrt(np.mean(errors**2, axis=0))
    assert rms_t < 0.002 and rms_r < 0.08  # the targets: 5 mm, 0.15 deg
    assert motions[0].tracks.shape == (motions[0].inliers, 2, 2)


def test_the_tracks_alone_recover_the_motion_to_millimetres(pairs):
    """Without frame j's depth: PnP on the tracks, coarser."""
    images, depths, truth, K = pairs
    motions = [rgbd_motion(images[k], depths[k], images[k + 1], K) for k in range(len(truth))]
    errors = np.array([_errors(m, T)[:2] for m, T in zip(motions, truth, strict=True)])
    steps = np.linalg.norm(truth[:, :3, 3], axis=1)
    rms_t, rms_r = np.sqrt(np.mean(errors**2, axis=0))
    assert rms_t < 0.5 * np.sqrt(np.mean(steps**2)) and rms_t < 0.008  # under half a step, under 8 mm
    assert rms_r < 0.25


def test_noisy_depth_still_recovers_the_motion(pairs):
    images, depths, truth, K = pairs
    rng = np.random.default_rng(5)

    def noisy(z):
        z = (z + rng.normal(0.0, 1.5e-3, z.shape) * z**2).astype(np.float32)
        z[rng.random(z.shape) < 0.05] = 0.0  # holes
        return z

    errors = []
    for k in range(0, len(truth), 2):
        motion = rgbd_motion(images[k], noisy(depths[k]), images[k + 1], K, depth_j=noisy(depths[k + 1]))
        assert motion.valid
        errors.append(_errors(motion, truth[k])[:2])
    rms_t, rms_r = np.sqrt(np.mean(np.square(errors), axis=0))
    assert rms_t < 0.006 and rms_r < 0.2  # the targets with Kinect-like noise: 8 mm, 0.25 deg


def test_a_textureless_wall_or_no_depth_gives_no_motion(pairs):
    images, depths, _, K = pairs
    wall = np.full_like(images[0], 128)
    motion = rgbd_motion(wall, depths[0], wall, K)
    assert not motion.valid and np.isnan(motion.pose).all() and "corners" in motion.reason
    blank = rgbd_motion(images[0], np.zeros_like(depths[0]), images[1], K)
    assert not blank.valid and "depth" in blank.reason


def test_depth_of_another_size_is_refused(pairs):
    images, depths, _, K = pairs
    with pytest.raises(InputError, match="registered"):
        rgbd_motion(images[0], depths[0][:-1], images[1], K)
    with pytest.raises(InputError, match="registered"):
        rgbd_motion(images[0], depths[0], images[1], K, depth_j=depths[1][:, :-1])


def test_the_covariance_is_consistent_by_monte_carlo():
    """The NEES of the motions against the truth, over 5 x 40 pairs of trajectories no choice saw: its mean
    in [3, 12] (the fixed filter can trust the covariance as given)."""
    values = []
    for seed in (51, 52, 53, 54, 55):
        sequence = demo_sequence(41, seed)
        pose, log_var, valid = geometric_rpr(sequence, progress=False)
        true = se3.to_pose_vector(se3.inverse(sequence.poses[:-1]) @ sequence.poses[1:])
        assert valid.mean() > 0.9
        values.append(np.sum((pose[valid] - true[valid]) ** 2 / np.exp(log_var[valid]), axis=1))
    assert 3.0 <= np.mean(np.concatenate(values)) <= 12.0


def test_a_sequence_without_intrinsics_is_refused():
    sequence = dataclasses.replace(demo_sequence(3, 1), intrinsics=None)
    with pytest.raises(InputError, match="demo-seed1: the geometric RPR needs the camera's intrinsics"):
        geometric_rpr(sequence, progress=False)


def test_run_takes_the_geometric_rpr_from_a_dataset_with_depth(tmp_path, capsys):
    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    data = write_dataset(tmp_path / "data", frames=12, sequences=1, size=(128, 96), progress=False)
    args = ["run", str(data), "--models", str(DEMO_MODELS), "--quiet", "--noise", "fixed"]
    assert main([*args, "--rpr", "geometric", "-o", str(tmp_path / "geo.tum"),
                 "--predictions", str(tmp_path / "geo.npz")]) == 0  # fmt: skip
    from vkfpos_filter.data.predictions import load_predictions

    p = load_predictions(tmp_path / "geo.npz")
    assert p.rpr_valid is not None and p.rpr_valid.all() and p.rpr_log_var.shape == (11, 6)
    for k in (1, 2):
        (data / "seq-01" / f"frame-{k:06d}.depth.png").unlink()
    capsys.readouterr()
    assert main([*args, "--rpr", "geometric", "-o", str(tmp_path / "mono.tum"),
                 "--predictions", str(tmp_path / "mono.npz")]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "seq-01: no depth image for every frame, so the geometric RPR is monocular" in err
    p = load_predictions(tmp_path / "mono.npz")
    assert p.rpr_valid.all() and np.all(p.rpr_pose[:, :3] == 0.0)


def test_an_image_folder_takes_depth_and_intrinsics_from_the_command_line(tmp_path, capsys):
    import cv2

    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets.written import depth_millimetres
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 8, 21)
    (tmp_path / "images").mkdir()
    (tmp_path / "depth").mkdir()
    for k, image in enumerate(render_sequence(scene, poses, 128, 96)):
        cv2.imwrite(str(tmp_path / "images" / f"{k:04d}.png"), image[..., ::-1])
        cv2.imwrite(str(tmp_path / "depth" / f"{k:04d}.png"), depth_millimetres(scene.depth(poses[k], 128, 96)))
    K = Scene.opencv_intrinsics(128, 96)
    numbers = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    calibration = cv2.FileStorage(str(tmp_path / "camera.yaml"), cv2.FILE_STORAGE_WRITE)
    calibration.write("camera_matrix", K)
    calibration.write("distortion_coefficients", np.zeros(5))
    calibration.release()
    base = ["run", str(tmp_path / "images"), "--models", str(DEMO_MODELS), "--quiet", "--rpr", "geometric"]
    for intrinsics in (numbers, str(tmp_path / "camera.yaml")):
        out = tmp_path / "out.npz"
        assert main([*base, "--depth", str(tmp_path / "depth"), "--intrinsics", intrinsics, "-o",
                     str(tmp_path / "o.tum"), "--predictions", str(out)]) == 0  # fmt: skip
        from vkfpos_filter.data.predictions import load_predictions

        p = load_predictions(out)
        true = se3.to_pose_vector(se3.inverse(poses[:-1]) @ poses[1:])
        assert p.rpr_valid.all() and np.abs(p.rpr_pose[:, :3] - true[:, :3]).max() < 0.02
    capsys.readouterr()
    assert main([*base, "--intrinsics", numbers, "-o", str(tmp_path / "m.tum")]) == 0  # no depth: monocular
    assert "images: no depth image for every frame, so the geometric RPR is monocular" in capsys.readouterr().err
    assert main([*base, "-o", str(tmp_path / "x.tum")]) == 1  # no intrinsics
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "images" in err and "intrinsics" in err
    calibration = cv2.FileStorage(str(tmp_path / "bad.yaml"), cv2.FILE_STORAGE_WRITE)
    calibration.write("camera_matrix", K)
    calibration.write("distortion_coefficients", np.array([0.1, 0.0, 0.0]))
    calibration.release()
    for bad, word in (("1,2,3", "fx,fy,cx,cy"), (str(tmp_path / "bad.yaml"), "distortion coefficients")):
        args = [*base, "--depth", str(tmp_path / "depth"), "--intrinsics", bad, "-o", str(tmp_path / "x.tum")]
        assert main(args) == 1
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and word in err
    assert not (tmp_path / "x.tum").exists()


def test_the_odometry_verb_joins_geometric_motions_to_an_apr_file(tmp_path, capsys):
    from vkfpos_filter.cli import main
    from vkfpos_filter.data.predictions import load_predictions
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    data = write_dataset(tmp_path / "data", frames=10, sequences=1, size=(128, 96), progress=False)
    assert main(["run", str(data), "--models", str(DEMO_MODELS), "--rpr", "none", "--quiet", "-o",
                 str(tmp_path / "apr.tum"), "--predictions", str(tmp_path / "apr.npz")]) == 0  # fmt: skip
    sequence = data / "seq-01"
    assert main(["odometry", str(sequence), "--apr", str(tmp_path / "apr.npz"), "-o", str(tmp_path / "j.npz"),
                 "--quiet"]) == 0  # fmt: skip
    joined, apr = load_predictions(tmp_path / "j.npz"), load_predictions(tmp_path / "apr.npz")
    assert np.array_equal(joined.apr_pose, apr.apr_pose) and joined.rpr_valid.all() and joined.rpr_pose.shape == (9, 6)
    assert main(["filter", str(tmp_path / "j.npz"), "-o", str(tmp_path / "ekf.tum")]) == 0
    capsys.readouterr()
    short = tmp_path / "short"
    write_dataset(short, frames=6, sequences=1, size=(128, 96), progress=False)
    assert main(["odometry", str(short / "seq-01"), "--apr", str(tmp_path / "apr.npz"), "-o",
                 str(tmp_path / "bad.npz")]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "same frames" in err and not (tmp_path / "bad.npz").exists()


def test_the_steps_geometry_cannot_answer_are_named_with_why(tmp_path, capsys):
    import cv2

    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    data = write_dataset(tmp_path / "data", frames=10, sequences=1, size=(128, 96), progress=False)
    cv2.imwrite(str(data / "seq-01" / "frame-000004.color.png"), np.full((96, 128, 3), 127, np.uint8))
    assert main(["run", str(data), "--models", str(DEMO_MODELS), "--rpr", "geometric", "--quiet", "--noise", "fixed",
                 "-o", str(tmp_path / "o.tum")]) == 0  # fmt: skip
    captured = capsys.readouterr()
    line = next(x for x in captured.err.splitlines() if "without a geometric motion" in x)
    assert "seq-01: 2 step(s)" in line and "3 (0 tracked corners (a textureless view?))" in line
    assert "4 (0 tracked corners" in line and "2 step(s) without a geometric motion bridged" in captured.out


def test_a_video_takes_its_depth_images_in_order(tmp_path, capsys):
    import cv2

    from vkfpos_filter.cli import main
    from vkfpos_filter.data.predictions import load_predictions
    from vkfpos_filter.datasets.written import depth_millimetres
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 8, 23)
    (tmp_path / "depth").mkdir()
    writer = cv2.VideoWriter(str(tmp_path / "room.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
    for k, image in enumerate(render_sequence(scene, poses, 128, 96)):
        writer.write(image[..., ::-1])
        cv2.imwrite(str(tmp_path / "depth" / f"d{k}.png"), depth_millimetres(scene.depth(poses[k], 128, 96)))
    writer.release()
    K = Scene.opencv_intrinsics(128, 96)
    base = ["run", str(tmp_path / "room.avi"), "--models", str(DEMO_MODELS), "--quiet", "--rpr", "geometric",
            "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--depth", str(tmp_path / "depth")]  # fmt: skip
    assert main([*base, "-o", str(tmp_path / "o.tum"), "--predictions", str(tmp_path / "p.npz")]) == 0
    p = load_predictions(tmp_path / "p.npz")
    true = se3.to_pose_vector(se3.inverse(poses[:-1]) @ poses[1:])
    assert p.rpr_valid.all() and np.abs(p.rpr_pose[:, :3] - true[:, :3]).max() < 0.005  # RGB-D, not monocular
    (tmp_path / "depth" / "d7.png").unlink()
    capsys.readouterr()
    assert main([*base, "-o", str(tmp_path / "x.tum")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "7 depth images for 8 frames" in err


def test_the_full_covariance_goes_into_the_predictions_file_and_back(tmp_path):
    from vkfpos_filter.data.predictions import Predictions, load_predictions, save_predictions
    from vkfpos_filter.errors import FileFormatError
    from vkfpos_filter.vision.odometry import with_geometric_rpr

    sequence = demo_sequence(12, 14)
    blank = np.full_like(sequence.read_image(5), 127)
    images = [blank if k == 5 else sequence.read_image(k) for k in range(12)]
    sequence = dataclasses.replace(sequence, _reader=lambda k: images[k])
    true = se3.to_pose_vector(sequence.poses)
    apr = Predictions(sequence.timestamps, true, None, None, None)
    p = with_geometric_rpr(apr, sequence, progress=False)
    assert list(np.flatnonzero(~p.rpr_valid)) == [4, 5]  # the steps into and out of the blank view
    valid = p.rpr_valid
    assert np.isnan(p.rpr_cov[~valid]).all()
    np.testing.assert_allclose(np.log(np.diagonal(p.rpr_cov[valid], axis1=1, axis2=2)), p.rpr_log_var[valid])
    assert np.abs(p.rpr_cov[valid][:, 0, 4]).max() > 0  # the translation and the rotation correlate
    save_predictions(tmp_path / "p.npz", p)
    q = load_predictions(tmp_path / "p.npz")
    np.testing.assert_array_equal(q.rpr_cov[valid], p.rpr_cov[valid])
    assert q.head(4).rpr_cov.shape == (3, 6, 6)
    arrays = dict(np.load(tmp_path / "p.npz"))
    bad = arrays["rpr_cov"].copy()
    bad[0, 0, 1] += 1e-3  # no longer symmetric
    cases = ((bad, "not symmetric at step 0"), (-arrays["rpr_cov"], "not positive definite at step 0"),
             (2 * arrays["rpr_cov"], "diagonal whose logarithm is not `rpr_log_var` at step 0"))  # fmt: skip
    for cov, message in cases:
        np.savez(tmp_path / "bad.npz", **{**arrays, "rpr_cov": cov})
        with pytest.raises(FileFormatError, match=message):
            load_predictions(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in arrays.items() if k != "rpr_log_var"})
    with pytest.raises(FileFormatError, match="rpr_cov.*needs"):
        load_predictions(tmp_path / "bad.npz")


def test_a_depth_in_another_unit_is_refused_with_the_figure_seen():
    from vkfpos_filter.vision.odometry import checked_depth, rgbd_motion
    from vkfpos_filter.workflows.demo import demo_sequence

    sequence = demo_sequence(2, 5)
    image_i, image_j = sequence.read_image(0), sequence.read_image(1)
    depth = sequence.read_depth(0)
    checked_depth(depth)  # metres: a camera's
    for wrong in (1000 * depth, depth / 1000):  # millimetres read as metres, and the other way
        with pytest.raises(InputError, match=r"`depth`: the valid depths' median is .* m.*--depth-scale"):
            rgbd_motion(image_i, wrong, image_j, sequence.intrinsics)
    checked_depth(np.zeros_like(depth))  # no valid depth: not a unit question (the step is missing)


def test_the_geometric_inputs_are_checked_for_sense_on_the_command_line(tmp_path, capsys):
    """A negative focal length given as a list, a principal point outside the image, frames of two sizes,
    --depth-scale on a dataset with its own depth and a folder of TIFF depth: each one line saying what is
    wrong, and nothing written."""
    import cv2

    from vkfpos_filter.cli import main
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 6, 23)
    (tmp_path / "images").mkdir()
    (tmp_path / "tiff").mkdir()
    for k, image in enumerate(render_sequence(scene, poses, 128, 96)):
        image = image if k != 3 else cv2.resize(image, (64, 48))  # frame 3 of another size
        cv2.imwrite(str(tmp_path / "images" / f"{k:04d}.png"), image[..., ::-1])
        cv2.imwrite(str(tmp_path / "tiff" / f"{k:04d}.tiff"), scene.depth(poses[k], 128, 96))
    data = write_dataset(tmp_path / "data", frames=6, sequences=1, size=(128, 96), progress=False)
    out = ["-o", str(tmp_path / "x.tum")]
    base = ["run", "--models", str(DEMO_MODELS), "--quiet", "--rpr", "geometric", *out]
    cases = [
        ([str(data), "--intrinsics", "-115.2,115.2,64,47.5"], "the focal length must be positive"),
        ([str(data), "--intrinsics", "115.2,115.2,-500,47.5"], "the principal point (-500, 47.5) lies outside"),
        ([str(data), "--depth-scale", "5000"], "seq-01 has its own, at its dataset's fixed scale"),
        ([str(tmp_path / "images"), "--intrinsics", "115,115,64,48"], "frame 3: `image` is 64x48 and the frame before"),
        ([str(tmp_path / "images"), "--intrinsics", "115,115,64,48", "--depth", str(tmp_path / "tiff")],
         "no .png depth images (found .tiff files); depth is read from 16-bit PNG only"),
    ]  # fmt: skip
    for args, message in cases:
        assert main([*base, *args]) == 1, args
        text = capsys.readouterr().err
        err = [line for line in text.splitlines() if ": error: " in line]
        assert len(err) == 1 and message in err[0] and "Traceback" not in text, (args, text)
    assert not (tmp_path / "x.tum").exists()


def test_a_motion_faster_than_the_bound_is_a_missing_step_with_why():
    """FrameOdometry marks a motion that implies more than ``max_speed`` missing, saying so; the default
    bound (5 m/s) keeps a hand-held camera's; FilterOptions refuses a bound that is not a positive speed."""
    from vkfpos_filter.data.motion_prior import DEFAULT_MAX_SPEED
    from vkfpos_filter.fusion.options import FilterOptions
    from vkfpos_filter.vision.camera import Camera
    from vkfpos_filter.vision.odometry import FrameOdometry

    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 3, 5)
    images = list(render_sequence(scene, poses, 128, 96))
    depths = [scene.depth(T, 128, 96) for T in poses]
    speed = np.linalg.norm((se3.inverse(poses[0]) @ poses[1])[:3, 3]) * 30.0
    assert 0.05 < speed < DEFAULT_MAX_SPEED
    for bound, valid in ((DEFAULT_MAX_SPEED, True), (0.5 * speed, False)):
        odometry = FrameOdometry(Camera(Scene.opencv_intrinsics(128, 96)), max_speed=bound)
        odometry.step(images[0], depths[0], 0.0)
        motion = odometry.step(images[1], depths[1], 1 / 30)
        assert motion.valid == valid
        if not valid:
            assert f"faster than the {bound:g} m/s bound (--max-speed)" in motion.reason
    for bad in (0.0, -1.0, float("nan"), "5"):
        with pytest.raises(InputError, match="`max_speed` must be a positive speed"):
            FilterOptions(max_speed=bad)


def test_skip_unreadable_makes_the_geometric_steps_around_a_corrupt_image_missing(tmp_path, capsys):
    """With --skip-unreadable a corrupt frame costs the geometric RPR the steps into and out of it (named,
    bridged); the others keep their motions, and without the flag the run stops at the frame in one line."""
    from vkfpos_filter.cli import main
    from vkfpos_filter.data.predictions import load_predictions
    from vkfpos_filter.datasets.synthetic import write_dataset
    from vkfpos_filter.workflows.demo import DEMO_MODELS

    data = write_dataset(tmp_path / "data", frames=10, sequences=1, size=(128, 96), scene=Scene.demo(), progress=False)
    (data / "seq-01" / "frame-000004.color.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    args = ["run", str(data), "--models", str(DEMO_MODELS), "--rpr", "geometric", "--quiet", "--noise", "fixed",
            "-o", str(tmp_path / "o.tum"), "--predictions", str(tmp_path / "p.npz")]  # fmt: skip
    assert main(args) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if " error: " in line]
    assert len(err) == 1 and "frame-000004.color.png" in err[0]
    assert main([*args, "--skip-unreadable"]) == 0
    line = next(x for x in capsys.readouterr().err.splitlines() if "without a geometric motion" in x)
    assert "2 step(s)" in line and "3 (frame 4 unreadable)" in line and "4 (frame 4 unreadable)" in line
    p = load_predictions(tmp_path / "p.npz")
    assert list(np.flatnonzero(~p.rpr_valid)) == [3, 4] and not p.apr_valid[4]
