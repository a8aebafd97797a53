"""The one clock of live operation.

Every byte that arrives (UWB or odometry port) is stamped with ``now()``: CLOCK_MONOTONIC in
seconds (``time.monotonic()``). It never jumps with NTP or DST, and it is the same clock for
every process on one host, so a `rosam sim-device` writing ground truth, or an odometry
sender stamping its lines, can share it. A recording stores these stamps and replays them.
"""
from __future__ import annotations

import time

now = time.monotonic
