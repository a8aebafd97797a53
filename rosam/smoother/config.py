"""Settings of the sliding-window iSAM2 smoother. Importing this does not import gtsam."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SmootherConfig:
    lag_s: float = 10.0
    range_sigma: float = 0.5
    robust_kernel: str = "huber"
