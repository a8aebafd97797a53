"""The docs: a README short enough to read, a site that builds strictly, a configuration reference
generated from the settings (so it cannot go stale) and `rosam config show`."""
import subprocess
import sys
from pathlib import Path

import pytest

from rosam.config_reference import markdown, settings, text

ROOT = Path(__file__).resolve().parents[1]


def test_readme_is_short_and_starts_with_the_two_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) < 250
    head = "\n".join(lines[:6])
    assert '.venv/bin/pip install -e ".[test]" && .venv/bin/rosam compare' in head
    assert ".venv/bin/python -m pytest -q" in head
    for page in ("commands", "sources", "devices", "live", "estimators", "evaluation", "results", "bench",
                 "configuration", "development"):
        assert f"(docs/{page}.md)" in "\n".join(lines), page
        assert (ROOT / "docs" / f"{page}.md").exists(), page


def test_the_docs_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
                        "-d", str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert (tmp_path / "site" / "configuration" / "index.html").exists()


def test_configuration_reference_is_generated_from_the_knobs():
    page = (ROOT / "docs" / "configuration.md").read_text()
    assert page == markdown(), ("docs/configuration.md is stale: regenerate it with "
                                "`.venv/bin/rosam config show --markdown > docs/configuration.md`")
    keys = [s.key for s in settings()]
    assert len(keys) == len(set(keys)) > 100
    assert "| `align` | `\"se2\"` | one of 'se2', 'sim2', 'origin', 'first_n', 'none' |" in page


def test_config_show_prints_every_setting_with_default_range_and_why(tmp_path):
    out = text()
    for s in settings():
        assert f"\n{s.key} = " in "\n" + out, s.key
    assert "run.stall_s = 1.0  (float; 0 < x)\n    one process() call longer than this" in out
    (tmp_path / "c.toml").write_text("[evaluation]\nalign = \"sim2\"\n")
    p = subprocess.run([sys.executable, "-m", "rosam", "config", "show", "--config", str(tmp_path / "c.toml")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert 'evaluation.align = "sim2"' in p.stdout and "rosam." in p.stdout
    (tmp_path / "bad.toml").write_text("[evaluation]\nalign = \"se3\"\n")
    p = subprocess.run([sys.executable, "-m", "rosam", "config", "show", "--config", str(tmp_path / "bad.toml")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().startswith("rosam: error:") and "Traceback" not in p.stderr
