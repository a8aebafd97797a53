"""``--anchors FILE``: known anchor positions, one ``id,x,y[,sigma]`` line each (metres;
'#' starts a comment). Sigma defaults to ``live.anchor_sigma``."""
from __future__ import annotations

from pathlib import Path

from rosam.core.errors import RosamError
from rosam.core.source import KnownAnchor


def load_anchors(path: str | Path, default_sigma: float) -> list[KnownAnchor]:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise RosamError(f"cannot read anchors file {path}: {e.strerror}") from None
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        f = [p.strip() for p in line.split(",")]
        try:
            if len(f) not in (3, 4) or not f[0]:
                raise ValueError
            sigma = float(f[3]) if len(f) == 4 else default_sigma
            out.append(KnownAnchor(f[0], float(f[1]), float(f[2]), sigma))
        except ValueError:
            raise RosamError(f"{path}:{n}: expected 'id,x,y[,sigma]', got {line!r}") from None
    return out
