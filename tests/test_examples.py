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
