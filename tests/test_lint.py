"""The code passes the project's lint rules (pyproject.toml [tool.ruff]); ruff is pinned in the
test extras, so a newer release's rules cannot fail a clean clone."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "renderer", "worker", "api", "tests", "bench"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
