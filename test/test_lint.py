"""Lint: ruff (pycodestyle, pyflakes, pydocstyle/numpydoc, import order) over the tree."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ruff_is_clean():
    ruff = Path(sys.executable).with_name('ruff')
    result = subprocess.run(
        [str(ruff), 'check', '--no-cache', 'bodyfit_ros', 'test', 'bench', 'launch', 'setup.py'],
        cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
