"""Smoke and behaviour tests of the filter, calibrate, eval, plot and compare verbs."""

import dataclasses
import json

import numpy as np
import pytest

from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.data.trajectory import Trajectory
from vkfpos_filter.data.trajectory_io import read_trajectory, write_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions


@pytest.fixture
def files(tmp_path):
    t, T = handheld_trajectory(300, seed=0)
    p = simulate_predictions(t, T, seed=1, outlier_rate=0.02)
    save_predictions(tmp_path / "pred.npz", p)
    write_trajectory(tmp_path / "gt.tum", Trajectory(t, T))
    return tmp_path


def test_filter_writes_tum_and_npz_and_prints_table(files, capsys):
    assert (
        main(["filter", str(files / "pred.npz"), "-o", str(files / "out.tum"), "--save-npz", str(files / "out.npz")])
        == 0
    )
    out = capsys.readouterr().out
    assert "APR updates rejected by the gate" in out and "smoother" in out and "RPR dead-reckoning" in out
    traj = read_trajectory(files / "out.tum")
    assert len(traj) == 300
    with np.load(files / "out.npz") as archive:
        assert set(archive.files) == {"timestamps", "pose", "cov", "nis", "accepted"}
        assert archive["cov"].shape == (300, 6, 6) and archive["accepted"].dtype == bool
        assert np.allclose(archive["pose"], traj.poses, atol=1e-8)


def test_filter_options(files, capsys):
    base = ["filter", str(files / "pred.npz"), "-o", str(files / "s.tum")]
    assert main(base + ["--smooth", "--no-gate", "--apr-scale", "2", "--rpr-scale", "1,2"]) == 0
    assert main(base + ["--estimator", "ukf", "--gate", "0.99"]) == 0
    assert main(base + ["--iterations", "2", "--reinit-after", "0"]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(base + ["--apr-scale", "-1"])
    with pytest.raises(SystemExit):
        main(base + ["--gate", "0.9", "--no-gate"])


def test_filter_reports_bad_file_in_one_line(files, capsys):
    np.savez(files / "bad.npz", timestamps=np.zeros(3))
    assert main(["filter", str(files / "bad.npz"), "-o", str(files / "x.tum")]) == 1
    err = capsys.readouterr().err
    assert "bad.npz: missing key(s)" in err and "Traceback" not in err
    assert not (files / "x.tum").exists()


def test_calibrate(files, capsys):
    assert main(["calibrate", str(files / "pred.npz"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert 0.7 < result["apr_scale"] < 1.4 and "filter_nees_after" in result and result["horizon"] == 30
    t, T = handheld_trajectory(300, seed=0)
    honest = simulate_predictions(t, T, seed=1)
    overconfident = dataclasses.replace(honest, apr_log_var=honest.apr_log_var - np.log(4.0))
    save_predictions(files / "over.npz", overconfident)
    assert main(["calibrate", str(files / "over.npz"), "--per-block"]) == 0
    out = capsys.readouterr().out
    assert "--noise fixed --apr-scale" in out and "RPR (chained over 30)" in out


def test_calibrate_never_suggests_scales_that_hurt(files, capsys):
    """RPR errors that persist from frame to frame: fitted frame by frame (horizon 1) the RPR looks
    honest and the fit makes the EKF worse, which is said instead of a command; over the default horizon
    the fit is suggested and halves the EKF's error."""
    t, T = handheld_trajectory(600, seed=0)
    p = simulate_predictions(t, T, seed=1, rpr_correlation=0.95, rpr_sigma=(0.003, 0.002))
    save_predictions(files / "persistent.npz", p)
    assert main(["calibrate", str(files / "persistent.npz"), "--per-block", "--horizon", "1"]) == 0
    out = capsys.readouterr().out
    assert "not suggested" in out and "--apr-scale" not in out
    assert main(["calibrate", str(files / "persistent.npz"), "--per-block", "--horizon", "1", "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    nees_worse = abs(np.log(fit["filter_nees_after"] / 6)) > abs(np.log(fit["filter_nees_before"] / 6))
    error_worse = np.any(np.array(fit["filter_error_after"]) > 1.01 * np.array(fit["filter_error_before"]))
    assert ("mean NEES moves away from 6" in out) == nees_worse and ("median error grows" in out) == error_worse
    assert main(["calibrate", str(files / "persistent.npz"), "--per-block", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["helps"] and min(result["rpr_scale"]) > 5
    assert result["filter_error_after"][0] < 0.8 * result["filter_error_before"][0]
    assert abs(result["filter_nees_after"] - 6) < abs(result["filter_nees_before"] - 6)


def test_calibrate_search_rpr_weighs_a_persistent_rpr_down(files, capsys):
    """RPR errors that persist (AR(1) 0.95) with honest marginal variances: the search by the EKF's error
    puts the RPR's variances up, ahead of the networks' own, and suggests it; the JSON holds every pair,
    best first."""
    paths = []
    for seed in (1, 2):
        t, T = handheld_trajectory(300, seed=seed)
        p = simulate_predictions(t, T, seed=seed, rpr_correlation=0.95, rpr_sigma=(0.003, 0.002), apr_correlation=0.9)
        paths.append(str(files / f"persistent{seed}.npz"))
        save_predictions(paths[-1], p)
    assert main(["calibrate", *paths, "--search-rpr", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    scores = [row["score"] for row in result["ranked"]]
    given = next(row for row in result["ranked"] if row["rpr_scale"] == [1.0, 1.0])
    assert scores == sorted(scores) and result["best"] == result["ranked"][0] and len(scores) == 54
    assert max(result["best"]["rpr_scale"]) >= 10 and result["best"]["score"] < given["score"] - 0.02
    assert main(["calibrate", *paths, "--search-rpr"]) == 0
    out = capsys.readouterr().out
    assert "--noise fixed --rpr-scale" in out and "chosen on these 2 file(s)" in out
    assert main(["calibrate", *paths]) == 1
    assert "calibrate fits one file, got 2; --search-rpr takes several" in capsys.readouterr().err


def test_eval_json_keys(files, capsys):
    main(["filter", str(files / "pred.npz"), "-o", str(files / "out.tum")])
    capsys.readouterr()
    assert main(["eval", str(files / "out.tum"), str(files / "gt.tum"), "--json", str(files / "r.json")]) == 0
    assert "ATE RMSE" in capsys.readouterr().out
    r = json.loads((files / "r.json").read_text())
    assert r["frames"] == 300
    for key in ("translation_m", "rotation_deg"):
        assert set(r[key]) == {"median", "mean", "rmse", "max"}
    assert set(r["rpe_translation_m"]) == {"rmse", "median"} and "ate_rmse_m" in r
    assert "0.25m,2deg" in r["success_rates"]
    assert (
        main(
            [
                "eval",
                str(files / "out.tum"),
                str(files / "gt.tum"),
                "--align",
                "sim3",
                "--rpe-delta",
                "0.2",
                "--rpe-unit",
                "m",
            ]
        )
        == 0
    )


def test_eval_of_too_few_or_degenerate_poses_says_so_without_nan(files, capsys):
    """One pose: no RPE pair, said in words (null in the JSON, n/a in compare's table); two poses cannot be
    aligned; a Sim(3) alignment of poses at one point has no scale."""
    gt = read_trajectory(files / "gt.tum")
    write_trajectory(files / "one.tum", Trajectory(gt.timestamps[:1], gt.poses[:1]))
    assert main(["eval", str(files / "one.tum"), str(files / "gt.tum"), "--json", str(files / "one.json")]) == 0
    out = capsys.readouterr().out
    assert "RPE (delta 1 frames): no pair of matched frames that far apart (1 matched)" in out and "nan" not in out
    assert json.loads((files / "one.json").read_text())["rpe_translation_m"]["rmse"] is None
    assert main(["compare", str(files / "gt.tum"), str(files / "one.tum")]) == 0
    assert "n/a" in (table := capsys.readouterr().out) and "nan" not in table
    write_trajectory(files / "two.tum", Trajectory(gt.timestamps[:2], gt.poses[:2]))
    assert main(["eval", str(files / "two.tum"), str(files / "gt.tum"), "--align", "se3"]) == 1
    assert "alignment needs at least 3 matched positions, got 2" in capsys.readouterr().err
    still = np.repeat(gt.poses[:1], 5, axis=0)
    write_trajectory(files / "still.tum", Trajectory(gt.timestamps[:5], still))
    assert main(["eval", str(files / "still.tum"), str(files / "gt.tum"), "--align", "sim3"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Sim(3) alignment needs the estimate's positions to spread; all 5" in err


def test_plot_and_compare(files, capsys):
    main(["filter", str(files / "pred.npz"), "-o", str(files / "ekf.tum"), "--save-npz", str(files / "ekf.npz")])
    main(["filter", str(files / "pred.npz"), "-o", str(files / "rts.tum"), "--smooth"])
    capsys.readouterr()
    png = files / "fig.png"
    assert (
        main(["plot", str(files / "ekf.tum"), str(files / "gt.tum"), "-o", str(png), "--cov", str(files / "ekf.npz")])
        == 0
    )
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert (
        main(
            ["compare", str(files / "gt.tum"), str(files / "ekf.tum"), str(files / "rts.tum"), "--names", "EKF", "RTS"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| EKF | 300 | none |" in out and "| RTS | 300 | none |" in out and "ATE (m)" in out
    assert "0.05m,5deg" in out  # the success rates
    assert main(["compare", str(files / "gt.tum"), str(files / "ekf.tum"), "--names", "a", "b"]) == 1


def test_saved_results_round_trip_into_compare(files, capsys):
    main(["filter", str(files / "pred.npz"), "-o", str(files / "ekf.tum"), "--save-npz", str(files / "ekf.npz")])
    main(["filter", str(files / "pred.npz"), "-o", str(files / "rts.tum"), "--smooth"])
    for name, suffix in (("ekf", ".json"), ("rts", ".npz")):
        source = files / ("ekf.npz" if name == "ekf" else "rts.tum")
        flag = "-o" if name == "ekf" else "--save-results"  # the older spelling stays an alias
        assert main(["eval", str(source), str(files / "gt.tum"), "--align", "se3", flag,
                     str(files / f"{name}_res{suffix}")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "calibration: mean NEES" in out  # kept under a rigid alignment
    saved = json.loads((files / "ekf_res.json").read_text())
    assert saved["settings"]["align"] == "se3" and saved["version"] and len(saved["per_frame"]["translation_m"]) == 300
    assert np.asarray(saved["aligned_estimate"]["pose"]).shape == (300, 4, 4)
    R = np.asarray(saved["alignment_transform"]["rotation"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    # the saved results compare without the ground truth, and equal a fresh comparison of the trajectories
    assert main(["compare", str(files / "ekf_res.json"), str(files / "rts_res.npz"), "--names", "EKF", "RTS",
                 "--json", str(files / "cmp.json"), "-o", str(files / "cmp.png")]) == 0  # fmt: skip
    from_saved = json.loads((files / "cmp.json").read_text())
    assert main(["compare", str(files / "ekf.npz"), str(files / "rts.tum"), "--gt", str(files / "gt.tum"),
                 "--align", "se3", "--names", "EKF", "RTS", "--json", str(files / "fresh.json")]) == 0  # fmt: skip
    assert json.loads((files / "fresh.json").read_text()) == from_saved
    assert (files / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    assert main(["compare", str(files / "ekf_res.json"), str(files / "rts.tum")]) == 1
    assert "needs the ground truth" in capsys.readouterr().err


def test_plot_overlays_several_estimates_and_takes_a_predictions_file_as_ground_truth(files, capsys):
    main(["filter", str(files / "pred.npz"), "-o", str(files / "ekf.tum"), "--save-npz", str(files / "ekf.npz")])
    main(["filter", str(files / "pred.npz"), "-o", str(files / "rts.tum"), "--smooth"])
    figure = files / "all.png"
    assert main(["plot", str(files / "ekf.npz"), str(files / "rts.tum"), "--gt", str(files / "pred.npz"),
                 "--names", "EKF", "RTS", "--align", "se3", "--color-error", "-o", str(figure)]) == 0  # fmt: skip
    assert "EKF 300, RTS 300" in capsys.readouterr().out and figure.read_bytes()[:4] == b"\x89PNG"
    assert main(["eval", str(files / "rts.tum"), str(files / "pred.npz")]) == 0  # its gt_pose
    assert "300 matched frames" in capsys.readouterr().out


def test_outputs_into_a_missing_folder_are_refused_before_any_work(files, capsys):
    before = sorted(p.name for p in files.iterdir())
    assert main(["filter", str(files / "pred.npz"), "-o", str(files / "no" / "such" / "out.tum")]) == 1
    err = capsys.readouterr().err
    assert "out.tum (-o): the folder" in err and "does not exist" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in files.iterdir()) == before


@pytest.mark.parametrize(
    "argv, victim",
    [
        (["filter", "{d}/pred.npz", "-o", "{d}/pred.npz"], "pred.npz"),
        (["filter", "{d}/pred.npz", "-o", "{d}/out.tum", "--save-npz", "{d}/pred.npz"], "pred.npz"),
        (["filter", "{d}/pred.npz", "-o", "{d}/same", "--save-npz", "{d}/./same"], None),
        (["eval", "{d}/gt.tum", "{d}/gt.tum", "--json", "{d}/gt.tum"], "gt.tum"),
        (["plot", "{d}/gt.tum", "{d}/gt.tum", "-o", "{d}/gt.tum"], "gt.tum"),
    ],
)
def test_no_verb_writes_over_its_inputs(files, capsys, argv, victim):
    before = {path.name: path.read_bytes() for path in files.iterdir()}
    assert main([a.format(d=files) for a in argv]) == 1
    err = capsys.readouterr().err
    assert "would overwrite the" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert {path.name: path.read_bytes() for path in files.iterdir()} == before  # nothing written or changed
    if victim:
        assert victim in err


def test_a_first_run_says_it_compiles(files, capsys, monkeypatch):
    import vkfpos_filter._kernels as kernels
    from vkfpos_filter.fusion import backends

    main(["filter", str(files / "pred.npz"), "-o", str(files / "warm.tum"), "--noise", "fixed"])
    capsys.readouterr()
    assert kernels.cold() is False  # compiled and cached by now
    main(["filter", str(files / "pred.npz"), "-o", str(files / "warm2.tum"), "--noise", "fixed"])
    assert "compiling the filter kernels" not in capsys.readouterr().err
    monkeypatch.setattr(kernels, "cold", lambda: True)
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(10**6, True))
    assert main(["filter", str(files / "pred.npz"), "-o", str(files / "small.tum"), "--noise", "fixed"]) == 0
    assert "compiling" not in capsys.readouterr().err  # within the budget: the numpy references run
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(100, True))
    assert main(["filter", str(files / "pred.npz"), "-o", str(files / "cold.tum"), "--noise", "fixed"]) == 0
    assert capsys.readouterr().err.count("compiling the filter kernels once") == 1
