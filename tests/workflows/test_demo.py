"""`vkfpos demo` with the shipped models: runs, writes its files, and shows the paper's effect."""

import ast
import fnmatch
import json
import re

from _helpers import ROOT

from vkfpos_filter.cli import main
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.networks.onnx_models import load_models
from vkfpos_filter.workflows.demo import DEMO_MODELS

EVAL_KEYS = {
    "frames",
    "translation_m",
    "rotation_deg",
    "ate_rmse_m",
    "rpe_translation_m",
    "rpe_rotation_deg",
    "success_rates",
}


def test_shipped_models_fit_the_contract():
    models = load_models(DEMO_MODELS)
    assert models.shared and models.has_rpr
    size = sum(p.stat().st_size for p in DEMO_MODELS.glob("*.onnx"))
    assert size < 8 * 2**20  # a few MB


def test_the_shipped_models_are_package_data():
    """A plain `pip install` carries every file of the demo models' folder (pyproject's package-data)."""
    pyproject = (ROOT / "pyproject.toml").read_text()
    patterns = ast.literal_eval(re.search(r"(?m)^vkfpos_filter = (\[.*\])$", pyproject).group(1))
    package = DEMO_MODELS.parent
    files = [path.relative_to(package).as_posix() for path in DEMO_MODELS.iterdir()]
    assert len(files) >= 4 and all(any(fnmatch.fnmatch(f, pattern) for pattern in patterns) for f in files)


def test_demo_writes_report_and_files(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "60", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "temporal (EKF)" in printed and "RPR dead-reckoning" in printed
    report = json.loads((out / "report.json").read_text())
    paper, geometric = {"single_shot", "rpr_only", "ekf", "smoother"}, {"rpr_only_geometric", "ekf_geometric",
                                                                       "smoother_geometric"}  # fmt: skip
    assert set(report["methods"]) == paper | geometric
    for result in report["methods"].values():
        assert EVAL_KEYS <= set(result)
    for name in ("single_shot", "rpr_only", "ekf", "smoother"):
        assert len(read_trajectory(out / f"{name}.tum")) in (60,)
    assert (out / "demo.png").read_bytes()[:4] == b"\x89PNG" and (out / "predictions.npz").is_file()
    assert sorted(p.name for p in out.iterdir()) == sorted(report["files"])  # the printed list is complete
    assert "wrote " + str(out) + "/: " + " ".join(report["files"]) in printed
    assert report["consistency"][0].startswith("single-shot (APR): mean NEES")  # what the filter's rests on
    assert any("the covariances add the APR's" in line for line in report["consistency"])  # unresolved persistence
    ekf = next(line for line in report["consistency"] if line.startswith("EKF: mean NEES"))
    assert "from the first refit's frame on (frame 45)" in ekf  # the causal filter: what it knew from there on


def test_demo_fusion_and_drift(tmp_path, capsys):
    """On the default held-out sequence the paper's system (the learned APR and RPR) puts the smoother ahead
    of the APR alone in both medians and the EKF in rotation (the APR's errors persist over this
    trajectory, which a causal filter cannot average out: its translation is behind here; over ten fresh
    trajectories the EKF is ahead in both medians, benchmarks/paper_system.py), while the RPR alone drifts
    beyond the APR in translation."""
    main(["demo", "--out", str(tmp_path), "--quiet"])
    capsys.readouterr()
    methods = json.loads((tmp_path / "report.json").read_text())["methods"]
    apr, ekf, smoother, rpr = (methods[k] for k in ("single_shot", "ekf", "smoother", "rpr_only"))
    assert ekf["frames"] == apr["frames"] == 300
    for block in ("translation_m", "rotation_deg"):
        assert smoother[block]["median"] < 0.9 * apr[block]["median"]
    assert ekf["rotation_deg"]["median"] < 0.95 * apr["rotation_deg"]["median"]
    assert rpr["translation_m"]["median"] > 1.3 * apr["translation_m"]["median"]
