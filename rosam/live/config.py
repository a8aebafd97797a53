"""Settings of `rosam live` (and of replaying its recordings) that make sense in a config file."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LiveConfig:
    baud: int = 115200
    # sigma of anchor positions read from device lines (DWM1001 `lec`), m: the module's
    # configured positions are typed in by hand, so they are priors, not truths.
    anchor_sigma: float = 0.1
    # Tag (robot antenna) height for the 3-D -> 2-D range projection, m. None: take it from
    # the device's own POS field when the line has one, else 0.
    tag_height: float | None = None
    max_line_bytes: int = 1024  # a "line" longer than this without a newline is garbage
    reconnect_backoff_s: float = 0.05  # first retry delay after an unplug; doubles per failure
    reconnect_backoff_max_s: float = 1.0
    read_timeout_s: float = 0.05  # serial read timeout: bounds how late a stop request is seen
    odom_max_dt_s: float = 1.0  # VEL intervals longer than this are not integrated (a gap)
    init_delay_s: float = 0.3  # DWM1001 --init: wait after "\r\r" before "lec\r"
    viewer_trail: int = 5000  # poses kept per estimator trajectory in the live view
