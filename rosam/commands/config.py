"""`rosam config show [--config FILE] [--markdown]`: every setting, its default, range and why."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("config", help="show every setting with its default, range and why",
                       description="Print every setting rosam reads from a TOML file (--config), with its "
                                   "default (or the value FILE sets), its sane range and why it exists.")
    p.add_argument("action", choices=["show"], help="show: print the settings")
    p.add_argument("--config", metavar="FILE", help="show the values this TOML file sets instead of the defaults")
    p.add_argument("--markdown", action="store_true", help="as the documentation's reference page (Markdown)")
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.config import load_config
    from rosam.config_reference import markdown, settings, text

    rows = settings(load_config(args.config))
    print(markdown(rows) if args.markdown else text(rows), end="")
    return 0
