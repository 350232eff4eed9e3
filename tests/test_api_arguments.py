"""The documented Python API checks its arguments at the boundary: None, a wrong type or a wrong shape is an
InputError naming the parameter, not a TypeError or AttributeError from deep inside."""

import numpy as np
import pytest

import vkfpos_filter as v
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.errors import InputError
from vkfpos_filter.workflows.demo import DEMO_MODELS

WRONG = [None, 42, np.zeros((3, 5))]


@pytest.fixture(scope="module")
def predictions():
    t, T = handheld_trajectory(20, seed=1)
    return simulate_predictions(t, T, seed=2)


CALLS = {
    "predictions": [v.filter_sequence, v.smooth_sequence, v.learn_noise, v.dead_reckoning, v.single_shot],
    "source": [lambda a: v.localize(a, DEMO_MODELS), lambda a: v.predict(a, DEMO_MODELS)],
    "path": [v.load_models, v.load_predictions, v.open_dataset, v.read_trajectory],
    "models": [v.Localizer],
    "trajectory": [lambda a: v.write_trajectory("never-written.tum", a)],
    "estimate": [lambda a: v.evaluate(a, a)],
}


@pytest.mark.parametrize("wrong", WRONG, ids=["None", "int", "array"])
@pytest.mark.parametrize("parameter, call", [(p, c) for p, calls in CALLS.items() for c in calls])
def test_wrong_arguments_are_an_input_error_naming_the_parameter(parameter, call, wrong, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=parameter):
        call(wrong)
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_string_path_is_taken_for_models():
    localizer = v.Localizer(str(DEMO_MODELS), noise="fixed")
    assert localizer.models.shared and len(localizer) == 0


def test_options_with_wrong_types_name_the_field():
    for field, value in [("gate", "x"), ("gate", True), ("reinit_after", "x"), ("iterations", 0),
                         ("em_iterations", 1.5), ("apr_scale", "x"), ("acceleration", None)]:  # fmt: skip
        with pytest.raises(InputError, match=field.split("_")[0]):
            v.FilterOptions(**{field: value})


def test_ragged_and_mismatched_arrays(predictions):
    p = predictions
    with pytest.raises(InputError, match="apr_pose.*ragged"):
        v.Predictions(p.timestamps[:2], [[0.0] * 6, [0.0] * 5], None, None, None)
    with pytest.raises(InputError, match="timestamps"):
        v.Predictions(None, p.apr_pose, None, None, None)
    with pytest.raises(InputError, match="one length"):
        v.Trajectory(np.arange(3.0), np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(InputError, match="decrease"):
        v.Trajectory(np.array([0.0, 2.0, 1.0]), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(InputError, match="predictions"):
        v.save_predictions("never.npz", None)
