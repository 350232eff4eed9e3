"""Property-based corruption of valid predictions, trajectory and model files (truncation, byte flips,
NaN/inf, extreme values, wrong dtypes and shapes, missing keys).

Whatever the corruption, the library either raises a VkfposError that names the file, or returns a
result that is finite with symmetric positive definite covariances; the command line answers with
status 0, or 1 and one line. Never a traceback, never NaN.
"""

import io
import os

import _onnx_models as build
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vkfpos_filter import VkfposError
from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import load_predictions, save_predictions
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import read_trajectory, write_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.fusion.sequences import filter_sequence, smooth_sequence
from vkfpos_filter.networks.onnx_models import load_model

#: A numpy warning (overflow, invalid value) on corrupted input is a failure too: it means arithmetic ran
#: on values that should have been refused.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

#: Examples per property (more with VKFPOS_FUZZ_EXAMPLES=1000 for a longer search).
EXAMPLES = int(os.environ.get("VKFPOS_FUZZ_EXAMPLES", "100"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
EXTREMES = (np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0, -1.0, 1e20)
DTYPES = ("U8", "complex128", "int8", "bool", "float16", "uint64")


@pytest.fixture(scope="module")
def valid_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("valid")
    t, T = handheld_trajectory(40, seed=21)
    p = simulate_predictions(t, T, seed=22)
    save_predictions(folder / "pred.npz", p)
    trajectory = Trajectory(t, T, np.tile(np.eye(6) * 1e-3, (len(t), 1, 1)))
    write_trajectory(folder / "traj.tum", trajectory)
    trajectory.save_npz(folder / "traj.npz")
    build.apr_head(folder / "apr_head.onnx")
    return folder


@st.composite
def byte_corruption(draw):
    """("truncate", share kept) or ("overwrite", [(relative position, byte), ...])."""
    if draw(st.booleans()):
        return "truncate", draw(st.floats(0.0, 1.0, exclude_max=True))
    edits = st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255))
    return "overwrite", draw(st.lists(edits, min_size=1, max_size=4))


def array_corruption(keys):
    """(change, key, ...): one key's values set to an extreme, its dtype or its shape changed, or dropped."""
    share, count = st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 5)
    return st.one_of(
        st.tuples(st.just("values"), st.sampled_from(keys), st.sampled_from(EXTREMES), share, count),
        st.tuples(st.just("dtype"), st.sampled_from(keys), st.sampled_from(DTYPES)),
        st.tuples(st.just("rows"), st.sampled_from(keys), share, count),
        st.tuples(st.just("columns"), st.sampled_from(keys), count),
        st.tuples(st.just("drop"), st.sampled_from(keys)),
    )


def _corrupt_bytes(raw, corruption):
    kind, how = corruption
    if kind == "truncate":
        return raw[: int(how * len(raw))]
    data = bytearray(raw)
    for where, value in how:
        data[int(where * len(data))] = value
    return bytes(data)


def _corrupt_arrays(arrays, corruption):
    change, key, *how = corruption
    arrays = dict(arrays)
    a = arrays.pop(key)
    if change == "values":
        value, where, count = how
        a = a.astype(np.float64)
        flat = a.reshape(-1)
        start = int(where * flat.size)
        flat[start : start + count] = value
    elif change == "dtype":
        a = a.astype(how[0])
    elif change == "rows":
        where, count = how
        a = a[: int(where * len(a))] if count % 2 else np.concatenate([a, a[-count:]])
    elif change == "columns":
        flat = a.reshape(len(a), -1)
        a = flat[:, : max(1, flat.shape[1] - how[0])]
    if change != "drop":
        arrays[key] = a
    return arrays


def _sound(trajectory):
    C = trajectory.covs
    return (
        np.isfinite(trajectory.poses).all()
        and (C is None or (np.isfinite(C).all() and (np.linalg.eigvalsh(C)[:, 0] > 0).all()))
        and (C is None or np.abs(C - np.swapaxes(C, 1, 2)).max() <= 1e-12 * np.abs(C).max())
    )


def _write_corrupted(source, target, corruption):
    """``source`` corrupted as ``corruption`` (drawn from a strategy above) into ``target``."""
    if corruption[0] in ("truncate", "overwrite"):
        target.write_bytes(_corrupt_bytes(source.read_bytes(), corruption))
        return
    with np.load(source) as archive:
        arrays = {key: archive[key] for key in archive.files}
    buffer = io.BytesIO()
    np.savez(buffer, **_corrupt_arrays(arrays, corruption))  # object arrays get pickled: readers must refuse
    target.write_bytes(buffer.getvalue())


def _library_outcome(read, path, use):
    """Either a VkfposError naming ``path`` (from reading it or using what was read) or a sound result
    of ``use(read(path))``."""
    try:
        assert use(read(path))
    except VkfposError as error:
        assert str(path) in str(error), error


@FUZZ
@given(corrupt=st.one_of(byte_corruption(), array_corruption(("timestamps", "apr_pose", "apr_log_var", "rpr_pose",
                                                                "rpr_log_var", "apr_valid", "gt_pose"))))  # fmt: skip
def test_corrupt_predictions_are_refused_or_filtered_soundly(valid_files, tmp_path, corrupt):
    path = tmp_path / "bad.npz"
    _write_corrupted(valid_files / "pred.npz", path, corrupt)

    def use(predictions):
        return all(_sound(run(predictions, noise="fixed")) for run in (filter_sequence, smooth_sequence))

    _library_outcome(load_predictions, path, use)


@FUZZ
@given(corrupt=st.one_of(byte_corruption(), array_corruption(("timestamps", "pose", "cov"))))
def test_corrupt_npz_trajectories_are_refused_or_read_soundly(valid_files, tmp_path, corrupt):
    path = tmp_path / "bad.npz"
    _write_corrupted(valid_files / "traj.npz", path, corrupt)
    _library_outcome(lambda p: read_trajectory(p, "npz"), path, _sound)


@FUZZ
@given(corrupt=byte_corruption())
def test_corrupt_text_trajectories_are_refused_or_read_soundly(valid_files, tmp_path, corrupt):
    path = tmp_path / "bad.tum"
    _write_corrupted(valid_files / "traj.tum", path, corrupt)
    _library_outcome(lambda p: read_trajectory(p, "tum"), path, _sound)


@FUZZ
@given(corrupt=byte_corruption())
def test_corrupt_models_are_refused_or_give_finite_outputs(valid_files, tmp_path, corrupt):
    path = tmp_path / "bad.onnx"
    _write_corrupted(valid_files / "apr_head.onnx", path, corrupt)

    def use(model):
        outputs = model(feature=np.ones((3, 3), np.float32))
        return all(np.isfinite(v).all() and v.shape[0] == 3 for v in outputs.values())

    _library_outcome(load_model, path, use)


@settings(FUZZ, max_examples=max(10, EXAMPLES // 5))
@given(corrupt=st.one_of(byte_corruption(), array_corruption(("timestamps", "apr_pose", "rpr_pose", "apr_log_var"))))
def test_the_filter_verb_answers_in_one_line_and_leaves_its_input(valid_files, tmp_path, corrupt, capsys):
    path = tmp_path / "bad.npz"
    _write_corrupted(valid_files / "pred.npz", path, corrupt)
    before = path.read_bytes()
    out = tmp_path / "out.tum"
    out.unlink(missing_ok=True)
    capsys.readouterr()
    status = main(["filter", str(path), "-o", str(out), "--noise", "fixed"])
    err = capsys.readouterr().err.strip()
    assert path.read_bytes() == before
    if status == 0:
        assert _sound(read_trajectory(out))
    else:
        assert status == 1 and len(err.splitlines()) == 1 and str(path) in err and not out.exists(), err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"bad.npz"} | ({"out.tum"} if status == 0 else set()))
