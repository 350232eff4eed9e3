"""The predictions file: round trips, and a clear error for every malformation."""

import os

import numpy as np
import pytest

from vkfpos_filter import FileFormatError
from vkfpos_filter.data.predictions import Predictions, load_predictions, save_predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions


@pytest.fixture
def arrays():
    t, T = handheld_trajectory(20, seed=0)
    return simulate_predictions(t, T, seed=1).to_dict()


def _write(path, arrays):
    np.savez(path, **arrays)
    return path


def test_round_trip_block_and_axis(tmp_path, arrays):
    for layout in ("block", "axis"):
        t, T = handheld_trajectory(20, seed=0)
        p = simulate_predictions(t, T, seed=1, log_var=layout, apr_every=3)
        save_predictions(tmp_path / "p.npz", p)
        q = load_predictions(tmp_path / "p.npz")
        for key, value in p.to_dict().items():
            assert np.array_equal(getattr(q, key), value), key
        assert q.apr_log_var.shape[1] == (2 if layout == "block" else 6)
    del arrays


def test_optional_keys_default(tmp_path, arrays):
    del arrays["apr_valid"], arrays["gt_pose"]
    p = load_predictions(_write(tmp_path / "p.npz", arrays))
    assert p.apr_valid.all() and p.gt_pose is None


def test_invalid_frames_may_hold_nan(tmp_path, arrays):
    arrays["apr_valid"][3] = False
    arrays["apr_pose"][3] = np.nan
    arrays["apr_log_var"][3] = np.nan
    p = load_predictions(_write(tmp_path / "p.npz", arrays))
    assert not p.apr_valid[3]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.pop("apr_pose"), r"missing key\(s\) apr_pose"),
        (lambda a: a.update(apr_pose=a["apr_pose"][:, :5]), r"`apr_pose` has shape \(20, 5\), expected \(20, 6\)"),
        (lambda a: a.update(rpr_pose=a["rpr_pose"][:-1]), r"`rpr_pose` has shape \(18, 6\), expected \(19, 6\)"),
        (lambda a: a["apr_pose"].__setitem__((7, 2), np.nan), "`apr_pose` is NaN or inf at frame 7"),
        (lambda a: a["rpr_log_var"].__setitem__((4, 1), np.inf), "`rpr_log_var` is NaN or inf at frame 4"),
        (lambda a: a["timestamps"].__setitem__(5, 0.125), r"increasing at frame 5 \(0.13333333333333333 then 0.125\)"),
        (lambda a: a["apr_log_var"].__setitem__((9, 0), 45.0), r"`apr_log_var` is 45 at frame 9, outside"),
        (lambda a: a["rpr_log_var"].__setitem__((2, 1), -31.0), r"`rpr_log_var` is -31 at frame 2, outside"),
        (lambda a: a.update(apr_log_var=np.zeros((20, 3))), r"expected \(20, 2\) per block or \(20, 6\) per axis"),
        (lambda a: a.update(apr_valid=np.zeros(20, bool)), "at least one absolute measurement"),
        (lambda a: a.update(apr_valid=np.ones(19, bool)), r"`apr_valid` has shape \(19,\)"),
        (lambda a: a.update(gt_pose=a["gt_pose"][:, :3]), r"`gt_pose` has shape"),
        (lambda a: a.update(timestamps=np.array([], float)), "`timestamps`"),
        (lambda a: a.update(apr_pose=np.array(["a"] * 120).reshape(20, 6)), "must hold real numbers"),
    ],
)
def test_malformed_file_names_key_frame_and_expectation(tmp_path, arrays, change, message):
    change(arrays)
    path = _write(tmp_path / "bad.npz", arrays)
    with pytest.raises(FileFormatError, match=message) as error:
        load_predictions(path)
    assert "bad.npz" in str(error.value)


def test_not_an_archive(tmp_path):
    path = tmp_path / "p.npz"
    path.write_text("hello")
    with pytest.raises(FileFormatError, match="not an .npz archive .its first bytes read as text"):
        load_predictions(path)
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(FileFormatError, match="single array"):
        load_predictions(tmp_path / "single.npy")


def test_pickled_data_is_never_loaded_and_said_so(tmp_path, arrays):
    """A pickle, or an archive entry of Python objects: refused as such, without numpy's advice to load it
    unsafely."""
    np.save(tmp_path / "pickle.npy", np.array([{"timestamps": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match="pickled Python objects, which are never loaded") as raised:
        load_predictions(tmp_path / "pickle.npy")
    assert "allow_pickle" not in str(raised.value)
    arrays["timestamps"] = arrays["timestamps"].astype(object)
    with pytest.raises(FileFormatError, match=r"`timestamps` cannot be read \(it holds pickled Python objects"):
        load_predictions(_write(tmp_path / "objects.npz", arrays))


def test_failed_write_leaves_no_partial_file(tmp_path, arrays, monkeypatch):
    p = Predictions(**arrays)
    target = tmp_path / "out.npz"
    save_predictions(target, p)
    before = target.read_bytes()

    def broken_savez(file, **kwargs):
        file.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        save_predictions(target, p)
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["out.npz"]


def test_rotation_vectors_beyond_pi_are_read_as_the_same_rotation(tmp_path):
    """A rotation vector of norm 2 pi (the identity) made Jr singular and the ground-truth table crash."""
    from vkfpos_filter.cli import main
    from vkfpos_filter.data.predictions import wrap_rotation
    from vkfpos_filter.lie import se3

    t, T = handheld_trajectory(60, seed=3)
    p = simulate_predictions(t, T, seed=4)
    axis = np.array([0.0, 0.6, 0.8])
    raw = p.apr_pose.copy()
    raw[10, 3:] = 2 * np.pi * axis
    raw[20, 3:] = 1.5 * np.pi * axis
    wrapped = wrap_rotation(raw)
    assert np.allclose(se3.from_pose_vector(wrapped), se3.from_pose_vector(raw), atol=1e-12)
    assert np.linalg.norm(wrapped[:, 3:], axis=1).max() <= np.pi + 1e-12
    assert np.array_equal(wrapped[:10], raw[:10]) and raw[10, 3] == 0.0 and raw[10, 5] == 2 * np.pi * 0.8
    q = Predictions(p.timestamps, raw, p.apr_log_var, p.rpr_pose, p.rpr_log_var, gt_pose=p.gt_pose)
    save_predictions(tmp_path / "p.npz", q)
    assert main(["filter", str(tmp_path / "p.npz"), "-o", str(tmp_path / "o.tum")]) == 0


def test_head_keeps_the_first_frames_and_the_steps_between_them():
    t, T = handheld_trajectory(20, seed=95)
    p = simulate_predictions(t, T, seed=96, apr_every=2)
    head = p.head(7)
    assert len(head) == 7 and head.rpr_pose.shape == (6, 6) and head.rpr_log_var.shape[0] == 6
    np.testing.assert_array_equal(head.apr_valid, p.apr_valid[:7])
    np.testing.assert_array_equal(head.gt_pose, p.gt_pose[:7])
    head.apr_pose[0] += 1.0  # a copy
    assert not np.array_equal(head.apr_pose[0], p.apr_pose[0])
