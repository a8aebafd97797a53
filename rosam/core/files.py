"""Files written whole: a temp file beside the target, then a rename.

A reader never sees half a file, a crash or a full disk leaves the old file, and a symlink
planted where the file goes is replaced, never followed (rename replaces the link itself), so
a TUM file cannot be made to overwrite another file of the user's.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


def write_text_atomic(path: str | Path, text: str) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
