"""Folding variance factors into exported heads (models/vkfpos_models/rescale.py)."""

import numpy as np
import pytest
from vkfpos_models.rescale import main as rescale_main
from vkfpos_models.rescale import rescale_models

from vkfpos_filter.errors import InputError
from vkfpos_filter.localization.pipeline import predict
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence


def test_rescaled_heads_change_only_the_log_variances(tmp_path):
    rescale_models(DEMO_MODELS, tmp_path / "out", apr=(2.0, 1.0), rpr=(30.0, 0.5))
    sequence = demo_sequence(12, seed=5)
    before = predict(sequence, load_models(DEMO_MODELS), progress=False)
    after = predict(sequence, load_models(tmp_path / "out"), progress=False)
    assert np.array_equal(before.apr_pose, after.apr_pose) and np.array_equal(before.rpr_pose, after.rpr_pose)
    per_axis = before.apr_log_var.shape[1] // 2
    for shift, factors in ((after.apr_log_var - before.apr_log_var, (2.0, 1.0)),
                           (after.rpr_log_var - before.rpr_log_var, (30.0, 0.5))):  # fmt: skip
        assert np.abs(shift - np.log(np.repeat(factors, per_axis))).max() < 1e-4  # float32 log-variances
    assert (tmp_path / "out" / "encoder.onnx").read_bytes() == (DEMO_MODELS / "encoder.onnx").read_bytes()


def test_rescaling_writes_only_into_a_new_folder(tmp_path, capsys):
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="new folder"):
        rescale_models(DEMO_MODELS, tmp_path / "taken", rpr=(2.0, 2.0))
    with pytest.raises(SystemExit) as exit_:
        rescale_main([str(DEMO_MODELS), "-o", str(tmp_path / "bad"), "--rpr", "0", "1"])
    assert exit_.value.code == 2 and not (tmp_path / "bad").exists()  # nothing half-written
    assert capsys.readouterr().err.strip().endswith("must be two positive numbers (translation, rotation), got [0. 1.]")
