"""`rosam export SOURCE --out FILE [--format log|pyfg]`: write any source to rosam's own log
format, or to PyFG for CORA and other range-aided SLAM tools."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write any source to a rosam log (JSON Lines)")
    p.add_argument("source", help="plaza1, plaza2, sim[:NAME][?k=v], log:PATH ...")
    p.add_argument("--out", required=True, metavar="FILE", help="log file to write")
    p.add_argument("--format", choices=("log", "pyfg"), default="log",
                   help="log: rosam's JSON Lines (default); pyfg: a PyFG factor graph (CORA, py-factor-graph)")
    p.add_argument("--force", action="store_true", help="replace FILE when it exists")
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.set_defaults(func=main)


def main(args) -> int:
    import os
    import tempfile
    from pathlib import Path

    from rosam.config import load_config
    from rosam.core.errors import RosamError
    from rosam.core.stream import checked_events
    from rosam.pipeline import report_problems
    from rosam.core.files import umask
    from rosam.sources import open_source
    from rosam.sources.logfile import write_log

    out = Path(args.out)
    if out.is_dir():
        raise RosamError(f"--out {out} is a folder; give a file name")
    if out.exists() and not args.force:
        raise RosamError(f"{out} exists; give --force to replace it")
    config = load_config(args.config)
    source = open_source(args.source, config)
    if not source.meta.finite:
        raise RosamError(f"source '{args.source}' never ends; record it with `rosam live --record` instead")
    # A temp file beside the target, renamed over it at the end: an interrupted export
    # leaves the old file (or none), never a truncated log.
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent if str(out.parent) else ".")
    except OSError as e:
        raise RosamError(f"cannot write {out}: {e.strerror}") from None
    try:
        with os.fdopen(fd, "w") as f:
            events = checked_events(source, source.problems, config.input)
            if args.format == "pyfg":
                n = _write_pyfg(source, f, events, config)
            else:
                n = write_log(source, f, events)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, out)
    except OSError as e:
        raise RosamError(f"cannot write {out}: {e.strerror}") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    print(f"wrote {n} events from {source.meta.name} to {out} ({args.format})")
    return report_problems(source)


def _write_pyfg(source, f, events, config) -> int:
    from rosam.sources.pyfg_write import write_pyfg

    n, names, robots = write_pyfg(source, f, events, range_sigma=config.ekf.noise.range_sigma)
    renamed = {a: lm for a, lm in names.items() if lm != f"L{a}"}
    if renamed:
        print("anchor ids renamed to PyFG landmarks: " + ", ".join(f"{a} -> {lm}" for a, lm in renamed.items()))
    renamed = {r: p for r, p in robots.items() if p != r}
    if renamed:
        print("robot ids renamed to PyFG pose names: " + ", ".join(f"{r} -> {p}" for r, p in renamed.items()))
    return n
