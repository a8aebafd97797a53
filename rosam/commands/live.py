"""`rosam live` (not built yet)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("live", help="(not built yet)")
    p.set_defaults(func=main)


def main(args) -> int:
    print("rosam live: not built yet")
    return 2
