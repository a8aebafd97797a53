"""Device formats: a name on the command line to its parser (and the encoder sim-device uses);
``auto`` finds the format in the bytes (rosam.live.formats.sniff)."""
from __future__ import annotations

import importlib

from rosam.core.errors import RosamError

# name -> (module, parser class)
FORMATS: dict[str, tuple[str, str]] = {
    "csv": ("rosam.live.formats.csv", "CsvParser"),
    "dwm1001": ("rosam.live.formats.dwm1001", "Dwm1001Parser"),
    "dwm1001-tlv": ("rosam.live.formats.dwm1001_tlv", "Dwm1001TlvParser"),
    "dwm3001": ("rosam.live.formats.dwm3001", "Dwm3001Parser"),
    "trek1000": ("rosam.live.formats.trek1000", "Trek1000Parser"),
    "makerfabs": ("rosam.live.formats.makerfabs", "MakerfabsParser"),
    "nlink": ("rosam.live.formats.nlink", "NlinkParser"),
}


AUTO = "auto"  # sniff the stream for one of FORMATS (rosam.live.formats.sniff)


def format_module(name: str):
    if name not in FORMATS:
        raise RosamError(f"unknown device format '{name}'; known: {', '.join(FORMATS)}")
    return importlib.import_module(FORMATS[name][0])


def make_parser(name: str, config=None, problems=None, notice=None):
    """The parser of format ``name``; ``auto`` gives one that finds the format in the bytes
    (``notice`` hears, as it happens, which format was found or that none was)."""
    if name == AUTO:
        from .sniff import AutoParser
        return AutoParser(config, problems, notice)
    return getattr(format_module(name), FORMATS[name][1])(config, problems)


def make_odometry_parser(config=None, problems=None):
    from .odometry import OdometryParser
    return OdometryParser(config, problems)
