"""`rosam sources`: the built-in sources and the simulator's scenarios."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("sources", help="list the sources and simulator scenarios")
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.sources import SOURCES

    print("sources:")
    for name, (_, _, needs_arg, desc) in SOURCES.items():
        print(f"  {name + (':PATH' if needs_arg else ''):12s} {desc}")
    try:
        from rosam.sources.sim import list_scenarios
    except ImportError:
        return 0
    print("simulator scenarios (sim:NAME, options as sim:NAME?key=value&key=value):")
    for name, desc in list_scenarios().items():
        print(f"  sim:{name:10s} {desc}")
    return 0
