"""The monocular RPR (vkfpos_filter.vision.monocular) on rendered pairs of known motion: a pure rotation recovered,
the essential matrix's rotation where the parallax resolves it, a textureless view missing, and its
covariance consistent over fresh trajectories (the rotation's NEES over 30 steps; the translation's under 1)."""

import dataclasses

import numpy as np
import pytest

from vkfpos_filter.datasets.synthetic import Scene, render_sequence, scene_trajectory
from vkfpos_filter.errors import InputError
from vkfpos_filter.lie import se3, so3
from vkfpos_filter.vision.camera import Camera
from vkfpos_filter.vision.monocular import (
    BIAS_EVERY,
    BIAS_MEASUREMENTS,
    BIAS_WINDOW,
    MIN_INLIERS,
    MONOCULAR_SPEED,
    essential_rotation,
    monocular_motion,
    window_bias,
)
from vkfpos_filter.vision.odometry import FrameOdometry, geometric_rpr
from vkfpos_filter.vision.tracking import gray
from vkfpos_filter.workflows.demo import demo_sequence


def _pair(U, size=(128, 96), seed=61):
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 2, seed)
    images = list(render_sequence(scene, np.stack([poses[0], poses[0] @ U]), *size))
    return images, Scene.opencv_intrinsics(*size)


def _rotation_error(motion, U):
    """Degrees between the motion's rotation and U's, and the rotation's NEES."""
    e = np.degrees(np.linalg.norm(so3.log(U[:3, :3].T @ so3.exp(motion.pose[3:]))))
    d = motion.pose[3:] - se3.to_pose_vector(U)[3:]
    return e, float(d @ np.linalg.solve(motion.cov[3:, 3:], d))


def test_a_pure_rotation_is_recovered_by_the_rotation_alone():
    U = se3.exp(np.array([0.0, 0.0, 0.0, 0.004, -0.012, 0.006]))
    (a, b), K = _pair(U)
    motion = monocular_motion(a, b, K, dt=1 / 30)
    assert motion.valid and motion.model == "rotation" and motion.inliers > 100
    error, nees = _rotation_error(motion, U)
    assert error < 0.1 and nees < 12
    assert np.all(motion.pose[:3] == 0.0)  # the translation is left to the motion prior
    np.testing.assert_allclose(np.diag(motion.cov)[:3], (MONOCULAR_SPEED / 30) ** 2, rtol=1e-9)


def test_the_essential_matrix_answers_where_the_parallax_resolves_the_translation(monkeypatch):
    from vkfpos_filter.vision import monocular

    U = se3.exp(np.array([0.15, 0.02, 0.0, 0.002, -0.004, 0.001]))  # 15 cm sideways
    (a, b), K = _pair(U, (320, 240))
    motion = monocular_motion(a, b, K, dt=1 / 30)
    assert motion.valid and motion.model == "essential"
    error, nees = _rotation_error(motion, U)
    monkeypatch.setattr(monocular, "MIN_PARALLAX", np.inf)
    alone = monocular_motion(a, b, K, dt=1 / 30)
    assert alone.model == "rotation" and _rotation_error(alone, U)[0] > 5 * error  # the turn the step reads as
    assert error < 0.3 and nees < 20


def test_the_essential_rotation_of_exact_correspondences_is_the_motions():
    rng = np.random.default_rng(5)
    K = Scene.opencv_intrinsics(128, 96)
    U = se3.exp(np.array([0.08, -0.02, 0.03, 0.01, -0.03, 0.02]))
    X = np.column_stack((rng.uniform(-1.5, 1.5, (80, 2)), rng.uniform(2.0, 5.0, 80)))  # frame i
    Y = (X - U[:3, 3]) @ U[:3, :3]  # frame j: R^T (X - t)
    u_i, u_j = ((P @ K.T)[:, :2] / P[:, 2:] for P in (X, Y))
    R, inliers, residuals, J = essential_rotation(u_i, u_j, K)
    assert np.degrees(np.linalg.norm(so3.log(U[:3, :3].T @ R))) < 1e-4
    assert inliers.mean() > 0.8 and J.shape == (inliers.sum(), 5)  # (recoverPose drops points it puts far)
    assert np.abs(residuals).max() < 1e-6
    assert essential_rotation(u_i[: MIN_INLIERS - 1], u_j[: MIN_INLIERS - 1], K) is None  # too few to trust


def test_a_textureless_view_gives_no_motion():
    (a, _), K = _pair(np.eye(4))
    wall = np.full_like(a, 128)
    motion = monocular_motion(wall, wall, K, dt=1 / 30)
    assert not motion.valid and np.isnan(motion.pose).all() and "corners" in motion.reason


def test_the_covariance_is_consistent_by_monte_carlo():
    """Over 3 x 40 pairs of trajectories no choice saw: the rotation's NEES (3 axes) integrated over 30 steps,
    where its bias adds up, in [1, 8], and a single step's conservative; the translation's (zero, the motion
    prior's variance) under 1."""
    integrated, single, translation = [], [], []
    for seed in (51, 52, 53):
        sequence = dataclasses.replace(demo_sequence(41, seed), _depth_reader=None)
        pose, log_var, valid = geometric_rpr(sequence, progress=False)
        true = se3.to_pose_vector(se3.inverse(sequence.poses[:-1]) @ sequence.poses[1:])
        assert valid.all()
        e, var = pose - true, np.exp(log_var)
        single.append(np.sum(e[:, 3:] ** 2 / var[:, 3:], axis=1))
        translation.append(np.sum(e[:, :3] ** 2 / var[:, :3], axis=1))
        for k in range(len(e) - 30 + 1):  # small angles: the rotation vectors' errors add
            integrated.append(np.sum(e[k : k + 30, 3:].sum(axis=0) ** 2 / var[k : k + 30, 3:].sum(axis=0)))
    assert 1.0 <= np.mean(integrated) <= 8.0
    assert np.mean(np.concatenate(single)) < 1.0
    assert np.mean(np.concatenate(translation)) < 1.0


def test_monocular_frames_need_increasing_timestamps():
    sequence = dataclasses.replace(demo_sequence(3, 1), _depth_reader=None)
    sequence = dataclasses.replace(sequence, timestamps=np.array([0.0, 0.1, 0.1]))
    with pytest.raises(InputError, match="frame 2 is not later than frame 1"):
        geometric_rpr(sequence, progress=False)


def _sideways_frames(steps, size=(128, 96), seed=61):
    """Frames 0 .. steps of a camera moving 16 mm sideways a frame while it turns slowly, and its step U."""
    scene = Scene.demo()
    _, poses = scene_trajectory(scene, 2, seed)
    U = se3.exp(np.array([0.016, 0.002, 0.0, 0.0005, 0.001, 0.0]))
    frames = np.stack([poses[0] @ np.linalg.matrix_power(U, k) for k in range(steps + 1)])
    return list(render_sequence(scene, frames, *size)), Scene.opencv_intrinsics(*size), U


@pytest.mark.parametrize("seed", [61, 64, 66])
def test_the_window_measures_the_turn_a_sideways_step_reads_as(seed):
    images, K, U = _sideways_frames(10, seed=seed)
    alone = monocular_motion(images[-2], images[-1], K, dt=1 / 30)
    bias = window_bias(images[0], images[-1], K, steps=10)
    windowed = monocular_motion(images[-2], images[-1], K, dt=1 / 30, bias=bias)
    assert alone.model == "rotation" and windowed.model == "windowed"
    assert _rotation_error(windowed, U)[0] < 0.3 * _rotation_error(alone, U)[0]
    assert windowed.cov[3, 3] < alone.cov[3, 3]  # less of the bias left to allow for


def test_frame_odometry_takes_out_the_mean_of_its_last_measurements():
    images, K, U = _sideways_frames(12)
    odometry = FrameOdometry(Camera(K, None))
    assert odometry.step(images[0], None, 0.0) is None
    motions = [odometry.step(image, None, 1 / 30) for image in images[1:]]
    assert all(m.valid for m in motions) and motions[0].model == "rotation" and motions[-1].model == "windowed"
    measured = [  # at every BIAS_EVERY-th step j, over the window of the BIAS_WINDOW steps (or all) before it
        window_bias(images[max(0, j - BIAS_WINDOW)], images[j], K, steps=min(j, BIAS_WINDOW))
        for j in range(BIAS_EVERY, 13, BIAS_EVERY)
    ]
    bias = np.mean([b for b in measured if b is not None][-BIAS_MEASUREMENTS:], axis=0)
    last = monocular_motion(images[-2], images[-1], K, dt=1 / 30, bias=bias)
    np.testing.assert_array_equal(motions[-1].pose, last.pose)
    assert _rotation_error(motions[-1], U)[0] < 0.5 * _rotation_error(motions[0], U)[0]


def test_frame_odometry_keeps_its_own_copies_of_a_reused_buffer():
    images, K, _ = _sideways_frames(6)
    images = [gray(image) for image in images]  # grey frames: nothing converted, so nothing copied on the way
    fresh, reused = FrameOdometry(Camera(K, None)), FrameOdometry(Camera(K, None))
    buffer = np.empty_like(images[0])
    for k, image in enumerate(images):
        buffer[...] = image  # a camera loop that reads every frame into one array
        a, b = fresh.step(image.copy(), None, 1 / 30 if k else 0.0), reused.step(buffer, None, 1 / 30 if k else 0.0)
        assert (a is None and b is None) or np.array_equal(a.pose, b.pose)
