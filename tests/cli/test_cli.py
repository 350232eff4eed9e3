import subprocess
import sys

import vkfpos_filter
from vkfpos_filter.cli import main


def test_version_and_help(capsys):
    try:
        main(["--version"])
    except SystemExit as exit:
        assert exit.code == 0
    assert vkfpos_filter.__version__ in capsys.readouterr().out
    assert main([]) == 0
    assert "usage: vkfpos" in capsys.readouterr().out


def test_console_entry_point_runs():
    result = subprocess.run([sys.executable, "-m", "vkfpos_filter", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert "VERB" in result.stdout


def test_library_imports_without_torch():
    code = "import sys, vkfpos_filter; assert 'torch' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_a_closed_pipe_ends_quietly(tmp_path, capsys, monkeypatch):
    """`vkfpos ... | head -1`: once the reader has gone, the verb stops with 141 (as a Unix tool killed by
    SIGPIPE) and no "Broken pipe" error."""
    from vkfpos_filter.data.predictions import save_predictions
    from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions

    t, T = handheld_trajectory(100, seed=0)
    save_predictions(tmp_path / "p.npz", simulate_predictions(t, T, seed=1))

    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    status = main(["filter", str(tmp_path / "p.npz"), "-o", str(tmp_path / "o.tum"), "--noise", "fixed"])
    monkeypatch.undo()
    assert status == 141
    err = capsys.readouterr().err  # (a first run on a fresh clone also says that it compiles)
    assert "error" not in err and "Broken pipe" not in err and "Traceback" not in err
