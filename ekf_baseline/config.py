"""Settings of the reference EKF (no numpy needed to read them)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EKFConfig:
    q_xy: float = 0.03
    q_theta: float = 0.05
    range_sigma: float = 0.1
    gate: float = 5.99
