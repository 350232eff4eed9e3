"""Rerun recordings (the [viewer] extra): what `--rerun` records, read back with Rerun's own reader; the
Localizer's recorder; the refusals; `vkfpos view`; the colours shared with the figures."""

import os
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.labels import COLOURS, colour
from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence

try:
    import rerun  # noqa: F401

    HAS_RERUN = True
except ImportError:
    HAS_RERUN = False
needs_rerun = pytest.mark.skipif(not HAS_RERUN, reason="the [viewer] extra (rerun-sdk) is not installed")
METHODS = ("single_shot", "rpr_only", "ekf", "smoother")


def _read(path):
    """(rows, columns) by (entity path, static) of a recording, from Rerun's RrdReader."""
    from rerun.chunk import RrdReader

    rows, columns = Counter(), defaultdict(set)
    for chunk in RrdReader(str(path)).stream():
        key = (chunk.entity_path, chunk.is_static)
        rows[key] += chunk.num_rows
        columns[key] |= set(chunk.to_record_batch().schema.names)
    return rows, columns


@pytest.fixture(scope="module")
def predictions(tmp_path_factory):
    t, T = handheld_trajectory(120, seed=81)
    path = tmp_path_factory.mktemp("recording") / "pred.npz"
    save_predictions(path, simulate_predictions(t, T, seed=82, outlier_rate=0.05))
    return path


@needs_rerun
def test_the_demo_records_every_frame_of_every_method(tmp_path, capsys):
    rrd = tmp_path / "demo" / "demo.rrd"  # into the --out folder the demo makes
    assert main(["demo", "--out", str(tmp_path / "demo"), "--quiet", "--rerun", str(rrd)]) == 0
    assert f"recorded {rrd}" in capsys.readouterr().out
    rows, columns = _read(rrd)
    frames = 300
    assert (
        rows["/world/ekf/camera/image", False] == frames
        and "EncodedImage:blob" in columns["/world/ekf/camera/image", False]
    )
    assert "Pinhole:image_from_camera" in columns["/world/ekf/camera", True]
    for method in (*METHODS, "ekf_geometric", "smoother_geometric", "rpr_only_geometric", "ground_truth"):
        assert (
            rows[f"/world/{method}", False] == frames
            and "Transform3D:translation" in columns[f"/world/{method}", False]
        )
        assert rows[f"/world/paths/{method}", True] == 1
        if method != "ground_truth":
            for kind in ("translation", "rotation"):
                assert rows[f"/errors/{kind}/{method}", False] == frames
    for method in ("ekf", "smoother", "ekf_geometric"):
        assert rows[f"/world/{method}/covariance", False] == frames
        assert "Ellipsoids3D:half_sizes" in columns[f"/world/{method}/covariance", False]
    assert ("/world/single_shot/covariance", False) not in rows  # the filters' ellipsoids only
    assert 250 < rows["/consistency/nis", False] < frames and rows["/consistency/gate", False] == frames
    assert rows["/world/ekf/camera/image/tracks", False] == frames - 1  # the geometric RPR's, each pair
    assert rrd.stat().st_size < 20 * 2**20


@needs_rerun
def test_filter_records_the_methods_against_the_truth_and_sends_nothing_elsewhere(predictions, tmp_path):
    rrd = tmp_path / "run.rrd"
    assert main(["filter", str(predictions), "-o", str(tmp_path / "o.tum"), "--rerun", str(rrd)]) == 0
    rows, columns = _read(rrd)
    for method in (*METHODS, "ground_truth"):
        assert rows[f"/world/{method}", False] == 120
    assert rows["/consistency/nees/ekf", False] == 120 and ("/world/ekf/camera/image", False) not in rows
    assert "SeriesLines:colors" in columns["/errors/translation/ekf", True]
    assert sorted(os.listdir(tmp_path)) == ["o.tum", "run.rrd"]


@needs_rerun
def test_a_localizer_records_each_step(tmp_path):
    from vkfpos_filter.evaluation.recording import Recorder
    from vkfpos_filter.localization.localizer import Localizer

    sequence = demo_sequence(8, seed=83, size=(128, 96))
    with Recorder(tmp_path / "live.rrd") as recorder:
        localizer = Localizer(DEMO_MODELS, lag=2, recorder=recorder)
        estimates = [localizer.step(sequence.read_image(i), sequence.timestamps[i]) for i in range(8)]
    rows, columns = _read(tmp_path / "live.rrd")
    assert rows["/world/ekf", False] == 8 and rows["/world/ekf/camera/image", False] == 8
    assert rows["/world/ekf/covariance", False] == 8 and rows["/consistency/apr_accepted", False] == 8
    assert rows["/world/smoother", False] == 6  # the lagged estimates, from frame 2 on
    assert rows["/consistency/nis", False] == sum(np.isfinite(e.nis) for e in estimates)


def test_without_the_extra_rerun_is_one_line_and_nothing_is_written(predictions, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    out = tmp_path / "o.tum"
    assert main(["filter", str(predictions), "-o", str(out), "--rerun", str(tmp_path / "r.rrd")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'vkfpos-filter[viewer]'" in err[0]
    assert not out.exists() and not (tmp_path / "r.rrd").exists()


def test_rerun_outputs_obey_the_output_rule(predictions, tmp_path, capsys):
    pytest.importorskip("rerun", reason="the [viewer] extra (rerun-sdk) is not installed: refused earlier")
    cases = [
        (str(predictions), "would overwrite"),  # an input of the run
        (str(tmp_path / "missing" / "r.rrd"), "missing"),  # a folder that does not exist
    ]
    for target, why in cases:
        code = main(["filter", str(predictions), "-o", str(tmp_path / "o.tum"), "--rerun", target])
        err = capsys.readouterr().err
        assert code == 1 and "--rerun" in err and why in err.lower(), err
    assert predictions.stat().st_size > 0 and not (tmp_path / "o.tum").exists()


def test_view_opens_a_viewer_or_says_how_to_get_one(tmp_path, monkeypatch, capsys):
    assert main(["view", str(tmp_path / "none.rrd")]) == 1
    assert "no such recording" in capsys.readouterr().err
    (tmp_path / "other.rrd").write_bytes(b"not a recording")
    assert main(["view", str(tmp_path / "other.rrd")]) == 1
    assert "not a Rerun recording" in capsys.readouterr().err
    rrd = tmp_path / "r.rrd"
    rrd.write_bytes(b"RRF2" + bytes(16))
    monkeypatch.setenv("DISPLAY", ":0")  # (without one, view says so first: tests/cli/test_first_hour.py)
    monkeypatch.setitem(sys.modules, "rerun", None)
    assert main(["view", str(rrd)]) == 1
    assert "pip install 'vkfpos-filter[viewer]'" in capsys.readouterr().err
    monkeypatch.delitem(sys.modules, "rerun")
    if not HAS_RERUN:
        return
    bin_dir, seen = tmp_path / "bin", tmp_path / "seen.txt"
    bin_dir.mkdir()
    (bin_dir / "rerun").write_text(f'#!/bin/sh\necho "$RERUN_ANALYTICS_ENABLED $@" > {seen}\n')
    (bin_dir / "rerun").chmod(0o755)
    monkeypatch.setenv("PATH", str(bin_dir))
    assert main(["view", str(rrd)]) == 0 and seen.read_text().strip() == f"false {rrd}"  # analytics asked off
    monkeypatch.setenv("PATH", str(tmp_path / "nowhere"))
    assert main(["view", str(rrd)]) == 1
    assert "no Rerun viewer" in capsys.readouterr().err


def test_each_method_has_one_colour_in_figures_and_recordings():
    assert colour("ekf") == colour("temporal (EKF)") == colour("temporal (UKF)") == COLOURS["ekf"]
    assert colour("single-shot (APR)") == COLOURS["single_shot"]
    assert len(set(COLOURS.values())) == len(COLOURS)  # told apart
    assert colour("my_estimate", 0) != colour("my_estimate", 1) and colour("my_estimate", 0) not in COLOURS.values()


def test_the_figure_draws_each_method_in_its_colour(tmp_path):
    from vkfpos_filter.evaluation.plots import Matched, report_figure

    t, T = handheld_trajectory(30, seed=84)
    figure = report_figure(tmp_path / "f.png", T, [Matched("temporal (EKF)", t, T, T), Matched("mine", t, T, T)])
    drawn = {line.get_color() for ax in figure.axes for line in ax.lines if line.get_label().startswith("temporal")}
    assert drawn == {"#{:02x}{:02x}{:02x}".format(*COLOURS["ekf"])}  # in every panel
    assert Path(tmp_path / "f.png").is_file()


@needs_rerun
def test_run_records_one_file_a_sequence_with_images_and_tracks(tmp_path, capsys):
    from vkfpos_filter.datasets.synthetic import write_dataset

    data = write_dataset(tmp_path / "data", frames=12, sequences=2, size=(128, 96), progress=False)
    args = [
        "run",
        str(data),
        "--models",
        str(DEMO_MODELS),
        "--quiet",
        "--rpr",
        "geometric",
        "-o",
        str(tmp_path / "o.tum"),
    ]
    assert main([*args, "--rerun", str(tmp_path / "run.rrd")]) == 0
    out = capsys.readouterr().out
    for name in ("run_seq-01.rrd", "run_seq-02.rrd"):  # named as -o's outputs are
        assert f"recorded {tmp_path / name}" in out
        rows, _ = _read(tmp_path / name)
        assert rows["/world/ekf/camera/image", False] == 12 and rows["/world/ground_truth", False] == 12
        assert rows["/world/ekf/camera/image/tracks", False] == 11 and rows["/world/ekf/covariance", False] == 12


@needs_rerun
def test_run_camera_records_each_frame(tmp_path):
    import cv2

    sequence = demo_sequence(20, 85, (128, 96))
    video = tmp_path / "room.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
    for i in range(20):
        writer.write(cv2.cvtColor(sequence.read_image(i), cv2.COLOR_RGB2BGR))
    writer.release()
    rrd = tmp_path / "live.rrd"
    assert main(["run", "--camera", str(video), "--models", str(DEMO_MODELS), "-o", str(tmp_path / "live.tum"),
                 "--rerun", str(rrd)]) == 0  # fmt: skip
    rows, _ = _read(rrd)
    assert rows["/world/ekf", False] == 20 and rows["/world/ekf/camera/image", False] == 20  # not the warm-up's


@needs_rerun
def test_a_recorder_into_a_missing_folder_is_refused(tmp_path):
    from vkfpos_filter import InputError
    from vkfpos_filter.evaluation.recording import Recorder

    with pytest.raises(InputError, match=r"missing/r.rrd: the folder .*missing does not exist"):
        Recorder(tmp_path / "missing" / "r.rrd")
    assert not (tmp_path / "missing").exists()


@needs_rerun
def test_a_url_nobody_answers_is_one_error_naming_it():
    from vkfpos_filter import InputError
    from vkfpos_filter.evaluation.recording import Recorder, is_url

    assert is_url("rerun+http://127.0.0.1:9876/relay") and not is_url("run.rrd")
    recorder = Recorder("rerun+http://127.0.0.1:9/relay")  # a port no viewer listens on
    with pytest.raises(InputError, match=r"rerun\+http://127.0.0.1:9/relay: no Rerun viewer answered there"):
        recorder.close()
