"""Settings of `rosam live` that make sense in a config file."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LiveConfig:
    baud: int = 115200
    anchor_sigma: float = 0.1  # sigma of anchor positions read from device lines (m)
