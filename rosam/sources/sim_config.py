"""Settings of the seeded simulator (a scenario's defaults, overridable per run)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SimConfig:
    seed: int = 0
    duration_s: float = 120.0
    range_sigma: float = 0.08
