"""Issue 25: the suite says what it does while the regression fixture measures (its minutes
were silent), one line per task on the terminal, past pytest's output capture."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_regression_fixture_prints_a_line_per_task():
    node = "tests/regression/test_regression.py::test_within_thresholds[sim:default?seed=0-deadreckoning]"
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", node], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    lines = p.stdout.splitlines()
    assert any(line.startswith("regression: measuring ") for line in lines), p.stdout
    done = [line for line in lines if line.startswith("regression: ") and " measured (" in line]
    assert done and done[-1].startswith("regression: 3/3 measured"), p.stdout
