"""Packaging a user can trust: the type check passes (and can fail), the version is written once,
the package says it is typed."""
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import rosam

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _mypy(*targets: str):
    pytest.importorskip("mypy")
    return subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--no-incremental", *targets], cwd=ROOT, capture_output=True, text=True, timeout=900)


def test_mypy_passes_on_the_package():
    p = _mypy("rosam", "ekf_baseline")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "Success" in p.stdout


def test_mypy_with_this_config_catches_a_type_error(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from rosam.core.trajectory import Trajectory\n\n"
                   "def f(t: Trajectory) -> int:\n    return t.xy\n")
    p = _mypy(str(bad))
    assert p.returncode == 1 and "Incompatible return value type" in p.stdout, p.stdout


def test_the_not_yet_clean_list_only_names_real_modules():
    listed = PYPROJECT["tool"]["mypy"]["overrides"][0]["module"]
    for mod in listed:
        path = ROOT / (mod.replace(".", "/") + ".py")
        assert path.exists() or (ROOT / mod.replace(".", "/") / "__init__.py").exists(), mod
    # the modules written or cleaned for issue 27 stay checked
    for mod in ("rosam.alignment", "rosam.rpe", "rosam.consistency", "rosam.metrics", "rosam.bagout.writer",
                "rosam.sources.bag", "rosam.sources.bag_topics", "rosam.runner", "rosam.pipeline"):
        assert mod not in listed, mod


def test_version_is_written_once():
    assert "version" not in PYPROJECT["project"] and "version" in PYPROJECT["project"]["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "rosam.__version__"}
    assert rosam.__version__.count(".") >= 2
    out = subprocess.run([sys.executable, "-m", "rosam", "--version"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.stdout.strip() == f"rosam {rosam.__version__}"
    assert f"## {rosam.__version__}" in (ROOT / "CHANGELOG.md").read_text() or \
        "## Unreleased" in (ROOT / "CHANGELOG.md").read_text()


def test_typed_and_classified():
    assert (ROOT / "rosam" / "py.typed").exists() and (ROOT / "ekf_baseline" / "py.typed").exists()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["rosam"]
    classifiers = PYPROJECT["project"]["classifiers"]
    assert "Typing :: Typed" in classifiers
    assert f"Programming Language :: Python :: {sys.version_info.major}.{sys.version_info.minor}" in classifiers
