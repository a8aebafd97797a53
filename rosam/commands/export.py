"""`rosam export SOURCE --out FILE`: write any source to rosam's own log format."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write any source to a rosam log (JSON Lines)")
    p.add_argument("source", help="plaza1, plaza2, sim[:NAME][?k=v], log:PATH ...")
    p.add_argument("--out", required=True, metavar="FILE", help="log file to write")
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.config import load_config
    from rosam.core.errors import RosamError
    from rosam.core.stream import checked_events
    from rosam.pipeline import report_problems
    from rosam.sources import open_source
    from rosam.sources.logfile import write_log

    source = open_source(args.source, load_config(args.config))
    if not source.meta.finite:
        raise RosamError(f"source '{args.source}' never ends; record it with `rosam live --record` instead")
    try:
        with open(args.out, "w") as f:
            n = write_log(source, f, checked_events(source, source.problems))
    except OSError as e:
        raise RosamError(f"cannot write {args.out}: {e.strerror}") from None
    print(f"wrote {n} events from {source.meta.name} to {args.out}")
    return report_problems(source)
