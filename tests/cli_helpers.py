"""What the bad-input tests share: the CLI run in-process, the one-line error they expect, and
metrics.json read back (never holding NaN or Infinity)."""
from __future__ import annotations

import json
from pathlib import Path

from rosam.cli import main as cli_main


def run(capsys, *args) -> tuple[int, str, str]:
    rc = cli_main([*map(str, args)])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return rc, out.out, out.err


def run_quiet(capsys, *args) -> tuple[int, str, str]:
    """``run`` without the progress bar."""
    return run(capsys, *args, "--no-progress")


def one_line_error(rc: int, err: str, *words: str) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rosam: error:"), err
    for w in words:
        assert w in err, (w, err)


def metrics(out: Path) -> dict:
    text = (out / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    return json.loads(text)
