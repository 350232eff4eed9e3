"""Every script in examples/ runs, and the README's Python example works."""

import re
import subprocess
import sys

import pytest
from _helpers import ROOT

EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(script, tmp_path):
    if "import torch" in script.read_text():  # the [train] extra's examples skip, saying so, without it
        pytest.importorskip("torch", reason=f"{script.name} needs the [train] extra (pip install -e '.[train]')")
    if "Recorder(" in script.read_text():  # and the [viewer] extra's
        pytest.importorskip("rerun", reason=f"{script.name} needs the [viewer] extra (pip install -e '.[viewer]')")
    result = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "out")], capture_output=True, text=True, cwd=tmp_path, timeout=600
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip()


def test_examples_exist():
    assert EXAMPLES


def test_readme_python_example():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(import numpy as np\nfrom vkfpos_filter import se3, so3\n.*?)```", readme, re.S)
    exec(compile(block.group(1), "README.md", "exec"), {})


def test_the_readme_first_screen_runs_as_pasted(tmp_path):
    """The demo, then the three ways in, each command and block as the README's first screen gives it."""
    readme = (ROOT / "README.md").read_text()
    screen = readme[: readme.index("## Conventions")]
    shell = re.findall(r"```bash\n(.*?)```", screen, re.S)
    python = re.findall(r"```python\n(.*?)```", screen, re.S)
    assert len(shell) == 2 and len(python) == 2
    subprocess.run([sys.executable, "-m", "vkfpos_filter", "demo", "--quiet"], cwd=tmp_path, check=True,
                   capture_output=True, timeout=600)  # fmt: skip
    commands = [line.split("#")[0].strip() for line in shell[1].splitlines() if line.strip()]
    for command in commands:
        result = subprocess.run(command, shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, (command, result.stderr)
        assert "not what the models were trained on" not in result.stderr
    for block in python:
        result = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True,
                                timeout=600)  # fmt: skip
        assert result.returncode == 0, (block, result.stderr)
    assert (tmp_path / "room.tum").exists()
