"""Trajectory files: round trips of every format, real files, association, malformed rows."""

import numpy as np
import pytest
from _helpers import FIXTURES, SHARED_DATA

from vkfpos_filter import FileFormatError, InputError
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import associate, detect_format, read_trajectory, write_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory
from vkfpos_filter.evaluation.reports import evaluate
from vkfpos_filter.lie import se3

EXCERPT = FIXTURES / "freiburg1_xyz-groundtruth-first400.txt"
DATA = SHARED_DATA / "trajectories"
needs_shared_data = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"needs {DATA}: the shared data beside the repository (CI has it)"
)


@pytest.fixture
def trajectory():
    t, T = handheld_trajectory(50, seed=0)
    return Trajectory(t + 1_400_000_000.0, T, np.broadcast_to(np.eye(6), (50, 6, 6)).copy())


@pytest.mark.parametrize(
    "format, name", [("tum", "a.tum"), ("tum", "a.txt"), ("euroc", "a.csv"), ("csv", "b.csv"), ("npz", "a.npz")]
)
def test_round_trip(tmp_path, trajectory, format, name):
    path = tmp_path / name
    write_trajectory(path, trajectory, format)
    assert detect_format(path) == format
    back = read_trajectory(path)
    assert np.allclose(back.timestamps, trajectory.timestamps, atol=1e-6 if format != "euroc" else 1e-6)
    assert np.allclose(back.poses, trajectory.poses, atol=2e-9)
    if format == "npz":
        assert np.array_equal(back.covs, trajectory.covs)


def test_kitti_round_trip_with_times(tmp_path, trajectory):
    write_trajectory(tmp_path / "poses.txt", trajectory, "kitti")
    assert detect_format(tmp_path / "poses.txt") == "kitti"
    np.savetxt(tmp_path / "times.txt", trajectory.timestamps, fmt="%.9f")
    back = read_trajectory(tmp_path / "poses.txt", times=tmp_path / "times.txt")
    assert np.allclose(back.poses, trajectory.poses, atol=1e-11)
    assert np.allclose(back.timestamps, trajectory.timestamps)
    assert np.array_equal(read_trajectory(tmp_path / "poses.txt").timestamps, np.arange(50))


EXCERPTS = FIXTURES


def test_real_tum_excerpt():
    """The first 400 poses of TUM fr1/xyz, kept in tests/data (CC BY 4.0): read on any clone."""
    path = EXCERPTS / "freiburg1_xyz-groundtruth-first400.txt"
    traj = read_trajectory(path)
    assert len(traj) == 400 and detect_format(path) == "tum"
    lines = [l for l in path.read_text().splitlines() if not l.startswith("#")]
    for k in (0, 199, 399):
        values = [float(x) for x in lines[k].split()]
        q = np.array(values[4:])
        R = se3.from_quaternion(np.zeros(3), q / np.linalg.norm(q), order="xyzw")[:3, :3]
        assert traj.timestamps[k] == values[0]
        assert np.allclose(traj.poses[k, :3, :3], R, atol=1e-6) and np.allclose(traj.poses[k, :3, 3], values[1:4])
    # a subsampled, jittered copy associates back onto its own frames
    rng = np.random.default_rng(2)
    keep = np.arange(0, 400, 3)
    est = Trajectory(traj.timestamps[keep] + rng.uniform(-0.002, 0.002, len(keep)), traj.poses[keep])
    i, j = associate(traj, est, max_diff=0.005)
    assert np.array_equal(i, keep) and np.array_equal(j, np.arange(len(keep)))


@needs_shared_data
def test_real_tum_file():
    traj = read_trajectory(DATA / "freiburg1_xyz-groundtruth.txt")
    assert len(traj) == 3000
    first = [1305031098.6659, 1.3563, 0.6305, 1.6380, 0.6132, 0.5962, -0.3311, -0.3986]
    lines = [l for l in (DATA / "freiburg1_xyz-groundtruth.txt").read_text().splitlines() if not l.startswith("#")]
    values = [float(x) for x in lines[0].split()]
    assert np.allclose(values, first, atol=1e-4)
    q = np.array(values[4:])
    assert np.allclose(
        traj.poses[0, :3, :3], se3.from_quaternion(np.zeros(3), q / np.linalg.norm(q), order="xyzw")[:3, :3]
    )
    assert np.allclose(traj.poses[0, :3, 3], values[1:4])


@needs_shared_data
def test_real_kitti_file():
    traj = read_trajectory(DATA / "KITTI_00_gt.txt", times=DATA / "KITTI_00_gt_times.txt")
    assert len(traj) == 4541
    row = np.array([float(x) for x in (DATA / "KITTI_00_gt.txt").read_text().splitlines()[100].split()])
    assert np.allclose(traj.poses[100, :3, :], row.reshape(3, 4), atol=1e-6)
    assert traj.timestamps[-1] > 400


@needs_shared_data
def test_real_euroc_file():
    traj = read_trajectory(DATA / "V102_groundtruth.csv")
    assert len(traj) == 16702
    line = (DATA / "V102_groundtruth.csv").read_text().splitlines()[1].split(",")
    assert traj.timestamps[0] == pytest.approx(int(line[0]) * 1e-9)
    w, x, y, z = (float(v) for v in line[4:8])
    R = se3.from_quaternion(np.zeros(3), [w, x, y, z], order="wxyz")[:3, :3]
    assert np.allclose(traj.poses[0, :3, :3], R, atol=1e-6)


def test_association_with_offset_and_jitter():
    rng = np.random.default_rng(1)
    t = np.arange(100) * 0.1
    a = Trajectory(t, se3.identity((100,)))
    b_times = t[::2] + 100.0 + rng.uniform(-0.004, 0.004, 50)
    b = Trajectory(b_times, se3.identity((50,)))
    i, j = associate(a, b, max_diff=0.01, offset=-100.0)
    assert np.array_equal(i, np.arange(0, 100, 2)) and np.array_equal(j, np.arange(50))
    with pytest.raises(InputError, match="no matching timestamps"):
        associate(a, b, max_diff=0.01)
    # a frame farther than max_diff is dropped
    b_times[10] += 0.02
    i, j = associate(a, Trajectory(b_times, se3.identity((50,))), max_diff=0.01, offset=-100.0)
    assert 10 not in j and len(j) == 49


@needs_shared_data
def test_association_real_tum_pair():
    gt = read_trajectory(DATA / "freiburg1_xyz-groundtruth.txt")
    est = read_trajectory(DATA / "freiburg1_xyz-rgbdslam.txt")
    i, j = associate(gt, est, max_diff=0.01)
    assert 700 < len(i) <= len(est)
    assert np.all(np.abs(gt.timestamps[i] - est.timestamps[j]) <= 0.01)


@pytest.mark.parametrize(
    "content, format, message",
    [
        ("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0\n", "tum", r"bad.txt:2: expected 8 columns"),
        ("# c\n0 1 2 3 0 0 0 1\n1 1 x 3 0 0 0 1\n", "tum", r"bad.txt:3: not a number"),
        ("0 1 2 3 0 0 0 2\n", "tum", r"bad.txt:1: quaternion norm 2"),
        ("1 1 2 3 0 0 0 1\n0 1 2 3 0 0 0 1\n", "tum", r"bad.txt:2: timestamp 0.0 is before the previous 1.0"),
        ("1 0 0 0 0 1 0 0 0 0 2 0\n", "kitti", r"bad.txt:1: the 3x3 block is not a rotation"),
        ("0 1 2 3 nan 0 0 1\n", "tum", r"bad.txt:1: NaN or inf"),
        ("1 2 3\n", None, r"bad.txt:1: cannot detect the format from 3 columns"),
        ("", "tum", r"bad.txt: no data lines"),
    ],
)
def test_malformed_rows_name_file_and_line(tmp_path, content, format, message):
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(FileFormatError, match=message):
        read_trajectory(path, format)


def test_malformed_csv_and_npz(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("time,x,y,z,qx,qy,qz\n0,1,2,3,0,0,0\n")
    with pytest.raises(FileFormatError, match=r"t.csv:1: the header lacks a column for qw"):
        read_trajectory(path, "csv")
    np.savez(tmp_path / "t.npz", timestamps=np.zeros(2))
    with pytest.raises(FileFormatError, match="missing key `pose`"):
        read_trajectory(tmp_path / "t.npz")
    with pytest.raises(FileNotFoundError):
        read_trajectory(tmp_path / "missing.tum")
    with pytest.raises(InputError, match="unknown trajectory format"):
        read_trajectory(path, "bag")


def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda a: a.update(timestamps=a["timestamps"][::-1].copy()),
            "frame 1: timestamp 8.0 is before the previous 9.0",
        ),
        (lambda a: a["timestamps"].__setitem__(4, float("nan")), "`timestamps` is NaN or inf at frame 4"),
        (lambda a: a["cov"].__setitem__((2, 0, 0), float("nan")), "`cov` frame 2 is not a finite symmetric"),
        (lambda a: a["cov"].__setitem__((5, 0, 0), -1.0), "`cov` frame 5 is not a finite symmetric"),
        (lambda a: a.update(nis=a["nis"][:-1]), "`nis` has shape (9,), expected (10,)"),
        (lambda a: a.update(accepted=a["accepted"][:-2]), "`accepted` has shape (8,), expected (10,)"),
        (lambda a: a.update(cov=a["cov"].astype(str)), "`cov` must hold real numbers"),
    ],
)
def test_npz_trajectories_are_checked_as_text_ones(tmp_path, change, message):
    arrays = {
        "timestamps": np.arange(10.0),
        "pose": se3.exp(np.tile([0.1, 0.0, 0.0, 0.0, 0.0, 0.05], (10, 1)) * np.arange(10)[:, None]),
        "cov": np.tile(np.eye(6) * 0.01, (10, 1, 1)),
        "nis": np.ones(10),
        "accepted": np.ones(10, bool),
    }
    read_trajectory(_npz(tmp_path / "good.npz", **arrays))
    change(arrays)
    with pytest.raises(FileFormatError) as error:
        read_trajectory(_npz(tmp_path / "bad.npz", **arrays))
    assert "bad.npz" in str(error.value) and message in str(error.value)


def _evo_matching_time_indices(stamps_1, stamps_2, max_diff, offset_2=0.0):
    """evo's sync.matching_time_indices written out: each stamp of the first, the argmin of the second."""
    first, second = [], []
    for i, stamp in enumerate(stamps_1):
        diffs = np.abs(np.asarray(stamps_2) + offset_2 - stamp)
        j = int(np.argmin(diffs))
        if diffs[j] <= max_diff:
            first.append(i)
            second.append(j)
    return first, second


def _evo_associate(reference, estimate, max_diff, offset):
    """evo's sync.associate_trajectories(ref, est, max_diff, offset) as indices (ref, est)."""
    if len(estimate) > len(reference):  # the second is longer: iterate over the first
        return _evo_matching_time_indices(reference.timestamps, estimate.timestamps, max_diff, offset)
    j, i = _evo_matching_time_indices(estimate.timestamps, reference.timestamps, max_diff, -offset)
    return i, j


def _with_repeats(trajectory, rows, rng):
    """Each listed row doubled with a slightly different pose (as real files repeat timestamps)."""
    keep = np.sort(np.concatenate([np.arange(len(trajectory)), rows]))
    poses = trajectory.poses[keep].copy()
    doubled = np.flatnonzero(np.diff(keep) == 0) + 1
    poses[doubled, :3, 3] += rng.normal(0.0, 0.01, (len(doubled), 3))
    return Trajectory(trajectory.timestamps[keep], poses)


def test_repeated_timestamps_are_read_as_evo_with_one_warning(tmp_path, caplog):
    path = tmp_path / "repeated.tum"
    path.write_text(
        "# t x y z qx qy qz qw\n1.0 0 0 0 0 0 0 1\n1.0 0.1 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n2.0 0 1 0 0 0 0 1\n"
    )
    with caplog.at_level("WARNING", logger="vkfpos_filter"):
        trajectory = read_trajectory(path)
    assert len(trajectory) == 4 and trajectory.poses[1, 0, 3] == 0.1  # every row kept, in file order
    (record,) = caplog.records
    assert "repeated.tum:3: 2 repeated timestamps" in record.getMessage()


@pytest.mark.parametrize("offset", [0.0, 0.004])
def test_association_and_ate_equal_evo_on_repeated_timestamps(tmp_path, offset):
    rng = np.random.default_rng(5)
    gt = read_trajectory(EXCERPT)
    gt = _with_repeats(gt, rng.choice(len(gt), 25, replace=False), rng)
    est = Trajectory(gt.timestamps[::3] + rng.uniform(-0.004, 0.004, len(gt.timestamps[::3])), gt.poses[::3].copy())
    est.poses[:, :3, 3] += rng.normal(0.0, 0.02, (len(est), 3))
    est = _with_repeats(est, rng.choice(len(est), 10, replace=False), rng)
    write_trajectory(tmp_path / "gt.tum", gt)
    write_trajectory(tmp_path / "est.tum", est)
    gt, est = read_trajectory(tmp_path / "gt.tum"), read_trajectory(tmp_path / "est.tum")
    for reference, estimate in ((gt, est), (est, gt)):  # either one the longer
        ours = associate(reference, estimate, max_diff=0.01, offset=offset)
        theirs = _evo_associate(reference, estimate, 0.01, offset)
        assert np.array_equal(ours[0], theirs[0]) and np.array_equal(ours[1], theirs[1])
    i, j = _evo_associate(gt, est, 0.01, offset)
    evo_ate = np.sqrt(np.mean(np.sum((gt.poses[i, :3, 3] - est.poses[j, :3, 3]) ** 2, axis=1)))
    ours = evaluate(est, gt, max_diff=0.01, offset=offset)
    assert ours["frames"] == len(i) and abs(ours["ate_rmse_m"] - evo_ate) <= 1e-9
    # evo's RPE (delta 1 frame) on the synced pair: E = inv(inv(Q_i) Q_j) inv(P_i) P_j, j = i + 1
    Q, P = gt.poses[i], est.poses[j]
    E = [np.linalg.inv(np.linalg.inv(Q[k]) @ Q[k + 1]) @ np.linalg.inv(P[k]) @ P[k + 1] for k in range(len(Q) - 1)]
    evo_rpe = np.sqrt(np.mean([np.sum(e[:3, 3] ** 2) for e in E]))
    assert abs(ours["rpe_translation_m"]["rmse"] - evo_rpe) <= 1e-9
