"""Source registry: ``plaza1``, ``sim:NAME?key=value``, ``log:PATH`` ... to a ``Source``.

A factory is ``open_X(arg, options, config) -> Source`` where ``arg`` is the text after the
colon (a scenario name or a path, or None) and ``options`` the ``?key=value&...`` pairs.
Modules are imported only when their source is chosen.
"""
from __future__ import annotations

import importlib
from urllib.parse import parse_qsl

from rosam.core.errors import SourceError
from rosam.core.source import Source

# name -> (module, factory, takes an argument, description)
SOURCES: dict[str, tuple[str, str, bool, str]] = {
    "plaza1": ("rosam.sources.plaza", "open_plaza1", False,
               "CMU Plaza1 real log (gtsam wheel): 1933 s, 4 radio beacons, RTK GPS truth"),
    "plaza2": ("rosam.sources.plaza", "open_plaza2", False,
               "CMU Plaza2 real log (gtsam wheel): 410 s, 4 radio beacons, RTK GPS truth"),
    "sim": ("rosam.sources.sim", "open_sim", False,
            "seeded simulator; sim:NAME for a scenario, ?key=value to override options, ?robot=ID for one robot of several"),
    "log": ("rosam.sources.logfile", "open_log", True,
            "log:PATH, rosam's own JSON Lines log (v1-v3; v3: several robots) or a `rosam live` recording"),
    "capture": ("rosam.sources.capture", "open_capture", True,
                "capture:PATH[?format=NAME|auto&tag=ID&rate=HZ&tag_height=M], a raw UWB byte capture (every tag; ?tag=ID for one)"),
    "bag": ("rosam.sources.bag", "open_bag", True,
            "bag:PATH[?ranges=/uwb/*/distance&odom=..&gt=/vicon/robot&robots=..], ROS 1 .bag, ROS 2 bag folder, .mcap or .db3"),
    "pyfg": ("rosam.sources.pyfg", "open_pyfg", True,
             "pyfg:PATH[?robot=A&dt=1], a PyFG factor graph (CORA): every robot, ?robot=ID for one; pyfg:goats_15 / goats_16 from the gtsam wheel"),
}

DEFAULT_SOURCE = "plaza2"


def split_spec(spec: str) -> tuple[str, str | None, dict[str, str]]:
    """``name[:arg][?k=v&...]`` -> (name, arg, options). For paths, '?' is only an option
    separator when the text after it looks like key=value pairs."""
    name, _, rest = spec.partition(":")
    options: dict[str, str] = {}
    if "?" in name:
        name, _, q = name.partition("?")
        options = dict(parse_qsl(q, keep_blank_values=True))
    arg = rest or None
    if arg and "?" in arg:
        head, _, q = arg.rpartition("?")
        pairs = parse_qsl(q, keep_blank_values=True)
        if pairs and all(k for k, _ in pairs):
            arg, options = head or None, dict(pairs)
    return name, arg, options


def open_source(spec: str, config) -> Source:
    name, arg, options = split_spec(spec)
    if name not in SOURCES:
        raise SourceError(f"unknown source '{spec}'; known: {', '.join(SOURCES)} (see `rosam sources`)")
    module, factory, needs_arg, _ = SOURCES[name]
    if needs_arg and not arg:
        raise SourceError(f"source '{name}' needs an argument: {name}:PATH")
    fn = getattr(importlib.import_module(module), factory)
    return fn(arg, options, config)
