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
