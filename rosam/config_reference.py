"""Every setting with its default, its sane range and why it exists, read from the knobs.

One walk over the ``Config`` dataclass tree serves `rosam config show` and the documentation's
configuration reference (docs/configuration.md, checked by a test to equal ``markdown()``), so
neither can go stale: a new knob appears in both, a changed default or reason too.
"""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass


@dataclass(frozen=True)
class Setting:
    key: str  # dotted, as in a TOML file: "rosam.window.lag_s"
    type: str
    default: object
    range: str  # "0 < x <= 5", "one of 'a', 'b'", or "" when the knob states none
    why: str


def _type_name(tp) -> str:
    name = getattr(tp, "__name__", None)
    return name if name and not typing.get_args(tp) else str(tp).replace("typing.", "")


def _range(meta) -> str:
    if not meta:
        return ""
    if meta.get("choices") is not None:
        return "one of " + ", ".join(map(repr, meta["choices"]))
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return ""
    left = "" if lo is None else f"{lo:g} {'<' if meta.get('lo_open') else '<='} "
    right = "" if hi is None else f" {'<' if meta.get('hi_open') else '<='} {hi:g}"
    return f"{left}x{right}"


def settings(obj=None, prefix: str = "") -> list[Setting]:
    """Every leaf setting of ``obj`` (default: ``Config()``), in declaration order."""
    if obj is None:
        from rosam.config import Config
        obj = Config()
    hints = typing.get_type_hints(type(obj))
    out: list[Setting] = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            out += settings(value, key + ".")
            continue
        out.append(Setting(key, _type_name(hints.get(f.name, type(value))), value, _range(f.metadata),
                           str(f.metadata.get("why", "")) if f.metadata else ""))
    return out


def _value(v) -> str:
    """A default as it would be written in TOML-like text."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "(none)"
    return json.dumps(v) if isinstance(v, (str, list, tuple, dict)) else repr(v)


def text(rows: list[Setting] | None = None) -> str:
    """`rosam config show`: one block per setting."""
    lines = []
    for s in rows if rows is not None else settings():
        head = f"{s.key} = {_value(s.default)}  ({s.type}" + (f"; {s.range}" if s.range else "") + ")"
        lines.append(head)
        if s.why:
            lines.append(f"    {s.why}")
    return "\n".join(lines) + "\n"


def markdown(rows: list[Setting] | None = None) -> str:
    """docs/configuration.md: one table per TOML section."""
    rows = rows if rows is not None else settings()
    parts = ["# Configuration reference", "",
             "Generated from the settings' declarations (`rosam config show --markdown`); a test fails when",
             "this page and the code disagree. Put any of these in a TOML file and pass it with `--config FILE`;",
             "an unknown key or a value out of its range is an error naming the key.", ""]
    section = None
    for s in rows:
        sec, _, name = s.key.rpartition(".")
        if sec != section:
            section = sec
            parts += ["", f"## `[{sec}]`", "", "| key | default | range | why |", "|---|---|---|---|"]
        why = s.why.replace("|", "\\|")
        parts.append(f"| `{name}` | `{_value(s.default)}` | {s.range.replace('|', '/') or '-'} | {why or '-'} |")
    return "\n".join(parts) + "\n"
