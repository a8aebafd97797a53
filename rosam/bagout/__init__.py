"""Estimates as a ROS 2 bag (MCAP or sqlite3), written by rosbags: no ROS install needed.

``messages`` builds the ROS messages from rosam's arrays; ``writer`` streams them into a bag
during the run and puts the file in place when it ends.
"""
from __future__ import annotations

from pathlib import Path

SUFFIXES = (".mcap", ".db3")


def check_name(target: str | Path) -> Path:
    """The bag's path, or a one-line error when its name says no storage rosbags writes. Light
    (no rosbags import), so `rosam live` checks it before it opens a port."""
    from rosam.core.errors import RosamError

    path = Path(target)
    if path.suffix not in SUFFIXES:
        raise RosamError(f"--bag-out {target}: the name must end in .mcap (MCAP) or .db3 (sqlite3)")
    return path
