"""A newcomer's first commands: the shipped models by their short name, a warning where the images are not
what the models know, and the compiled kernels cached outside the package."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from _helpers import demo_room

import vkfpos_filter
from vkfpos_filter.cli import main
from vkfpos_filter.datasets.synthetic import Scene, write_dataset
from vkfpos_filter.localization.trained_on import trained_size, trained_textures
from vkfpos_filter.networks.onnx_models import SHIPPED_MODELS, load_models, models_path


def test_the_shipped_models_have_a_short_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert models_path("demo") == SHIPPED_MODELS["demo"] and load_models("demo").has_rpr
    (tmp_path / "demo").mkdir()  # a folder of that name here is the user's: it wins
    assert models_path("demo") == Path("demo")


def test_run_warns_in_one_line_where_the_images_are_not_what_the_models_know(tmp_path, capsys):
    other = write_dataset(tmp_path / "room", frames=4, sequences=1, size=(32, 24), progress=False)
    assert main(["run", str(other), "--models", "demo", "-o", str(tmp_path / "a.tum"), "--quiet", "--noise",
                 "fixed"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "not what the models were trained on" in line]
    assert len(warnings) == 1, err
    width, height = trained_size(SHIPPED_MODELS["demo"])
    textures = trained_textures(SHIPPED_MODELS["demo"]) or "nearest"
    assert "synthetic scene 0" in warnings[0] and "images of 32x24" in warnings[0]
    assert "vkfpos synth --scene demo" in warnings[0] and f"--size {width}x{height}" in warnings[0]
    assert (f"--textures {textures}" in warnings[0]) == (textures != "nearest")
    known = write_dataset(tmp_path / "demo-room", frames=4, sequences=1, size=(width, height),
                          scene=Scene.demo(textures), progress=False)  # fmt: skip
    assert main(["run", str(known), "--models", "demo", "-o", str(tmp_path / "b.tum"), "--quiet", "--noise",
                 "fixed"]) == 0  # fmt: skip
    assert "not what the models were trained on" not in capsys.readouterr().err


def _index_path(env):
    code = "from vkfpos_filter._kernels.ekf import forward_into; print(forward_into._cache._cache_file._index_path)"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | env
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return Path(result.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("given", [False, True])
def test_the_compiled_kernels_are_cached_per_user_never_in_the_package(tmp_path, given):
    package = Path(vkfpos_filter.__file__).resolve().parent
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "mine")} if given else {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    index = _index_path(env).resolve()
    assert package not in index.parents
    assert (tmp_path / ("mine" if given else "cache/vkfpos_filter/numba")).resolve() in index.parents


def test_a_usage_error_is_two_lines_and_every_verb_shows_examples(capsys):
    from vkfpos_filter.cli import VERBS, build_parser

    for argv in (["run"], ["eval", "a.tum", "b.tum", "--no-such-option"], ["no-such-verb"]):
        with pytest.raises(SystemExit):
            main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 2 and err[0].startswith("usage: vkfpos") and "--help" in err[0], err
        assert "error:" in err[1]
    parser = build_parser()
    for verb in VERBS:
        with pytest.raises(SystemExit):
            parser.parse_args([verb, "--help"])
        text = capsys.readouterr().out
        assert "examples:\n  vkfpos " + verb in text, verb


def test_the_verbs_speak_alike(tmp_path, capsys):
    from vkfpos_filter.cli import build_parser
    from vkfpos_filter.data.trajectory import Trajectory
    from vkfpos_filter.data.trajectory_io import write_trajectory
    from vkfpos_filter.datasets.simulation import handheld_trajectory

    times, poses = handheld_trajectory(20)
    write_trajectory(tmp_path / "gt.tum", Trajectory(times, poses))
    assert main(["eval", str(tmp_path / "gt.tum"), "--gt", str(tmp_path / "gt.tum")]) == 0
    assert "20 matched frames" in capsys.readouterr().out
    assert main(["eval", str(tmp_path / "gt.tum")]) == 1
    assert "give the ground truth once" in capsys.readouterr().err
    parser = build_parser()
    for verb in ("demo", "synth", "run", "odometry", "quantize", "filter", "calibrate"):
        with pytest.raises(SystemExit):
            parser.parse_args([verb, "--help"])
        assert "--quiet" in capsys.readouterr().out, verb
    assert parser.parse_args(["view", "x.rrd", "-vv"]).verbose == 2  # -v after the verb too
    assert parser.parse_args(["-v", "view", "x.rrd"]).verbose == 1


def test_json_is_a_file_or_stdout_alike_on_every_verb_and_o_names_the_main_output(tmp_path, capsys):
    """`--json FILE` writes a file on eval, compare and calibrate; `--json -` and the bare flag print JSON
    alone on stdout (the tables and the notes kept off it); `-o` is eval's saved results and compare's
    figure, whose older spellings still work."""
    import json

    from vkfpos_filter.data.predictions import save_predictions
    from vkfpos_filter.data.trajectory import Trajectory
    from vkfpos_filter.data.trajectory_io import write_trajectory
    from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions

    times, poses = handheld_trajectory(60)
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    write_trajectory(gt, Trajectory(times, poses))
    moved = poses.copy()
    moved[:, :3, 3] += 0.05
    write_trajectory(est, Trajectory(times, moved))
    save_predictions(tmp_path / "p.npz", simulate_predictions(times, poses, seed=1))
    assert main(["eval", str(est), "--gt", str(gt), "--json", "-", "-o", str(tmp_path / "res.json")]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["frames"] == 60  # nothing but the JSON on stdout
    assert "wrote" in captured.err and (tmp_path / "res.json").is_file()
    assert main(["compare", str(tmp_path / "res.json"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["res"]["frames"] == 60
    assert main(["calibrate", str(tmp_path / "p.npz"), "--json", str(tmp_path / "fit.json")]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'fit.json'}"
    assert "apr_scale" in json.loads((tmp_path / "fit.json").read_text())
    assert main(["calibrate", str(tmp_path / "p.npz"), "--json", str(tmp_path / "p.npz")]) == 1  # the output rule
    assert "p.npz (--json)" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "res.json"), "--plot", str(tmp_path / "a.png")]) == 0
    assert main(["compare", str(tmp_path / "res.json"), "-o", str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "a.png").read_bytes()[:4] == (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


def test_consistency_shows_with_v_and_its_warnings_go_merged_to_stderr(tmp_path, capsys):
    scene, size = demo_room()
    data = write_dataset(tmp_path / "d", frames=60, sequences=2, size=size, scene=scene, progress=False)
    args = ["run", str(data), "--models", "demo", "-o", str(tmp_path / "a.tum"), "--quiet", "--noise", "fixed"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "mean NEES" not in captured.out and "warning" not in captured.out  # the tables and the files alone
    warnings = captured.err.strip().splitlines()
    assert warnings and all(line.startswith("vkfpos run: warning: ") and line.endswith("(see -v)") for line in warnings)
    assert len(warnings) == len(set(line.split(": ", 3)[-1] for line in warnings))  # one line a kind
    assert main([*args, "-v"]) == 0
    captured = capsys.readouterr()
    assert "mean NEES" in captured.out and "warning" not in captured.out
    assert "(see -v)" not in captured.err


def test_run_says_which_geometric_rpr_each_sequence_got(tmp_path, capsys):
    data = write_dataset(tmp_path / "d", frames=8, sequences=1, size=(128, 96), scene=Scene.demo(), progress=False)
    args = ["run", str(data), "--models", "demo", "--rpr", "geometric", "--quiet", "--noise", "fixed"]
    assert main([*args, "-o", str(tmp_path / "a.tum")]) == 0
    assert "geometric RPR: RGB-D" in capsys.readouterr().out


def test_view_without_a_display_says_so_in_one_line_and_starts_nothing(tmp_path, capsys, monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is X11's and Wayland's")
    recording = tmp_path / "run.rrd"
    recording.write_bytes(b"RRF2" + bytes(16))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert main(["view", str(recording)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no display here" in err[0] and "rerun run.rrd" in err[0]
    assert not (tmp_path / "home").exists()  # nothing written in the user's configuration
