"""`rosam compare` (not built yet)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("compare", help="(not built yet)")
    p.set_defaults(func=main)


def main(args) -> int:
    print("rosam compare: not built yet")
    return 2
