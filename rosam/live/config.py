"""Settings of `rosam live` (and of replaying its recordings and captures) that make sense in a
config file."""
from __future__ import annotations

from dataclasses import dataclass

from rosam.core.knob import knob


@dataclass
class LiveConfig:
    baud: int = knob(115200, lo=50, hi=20_000_000, why="serial baud rates outside this are typos")
    # sigma of anchor positions read from device lines (DWM1001 `lec`), m: the module's
    # configured positions are typed in by hand, so they are priors, not truths.
    anchor_sigma: float = knob(0.1, lo=0.0, hi=1000.0, why="0 locks the device's anchors; negative is no sigma")
    # Tag (robot antenna) height for the 3-D -> 2-D range projection, m. None: from the device's
    # own POS/est field, else estimated from ranges to anchors of known 3-D position; never 0 by default.
    tag_height: float | None = knob(None, lo=-1000.0, hi=1000.0, why="the 3-D -> 2-D projection's tag height (m); None: the device's own, else estimated from the ranges")
    # Ranges held while the tag height is still unknown; beyond this many they are passed on as
    # measured (3-D), counted, so a setup with no anchor heights is not silent.
    height_hold_ranges: int = knob(200, lo=0, hi=100000, why="bounds the wait for a tag height estimate")
    # Which tags feed the estimators when a stream carries several (rosam.live.tags): `tag` one,
    # `tags` a list named up front (the estimators' joint form then runs), neither: every tag.
    tag: str | None = knob(None, why="follow this one tag when a stream carries several (None: every tag, "
                                      "each estimated from its first range)")
    tags: list[str] | None = knob(None, why="the tags to follow, named up front: the others are left out, "
                                            "and an estimator with a joint form estimates them together")
    odom_tag: str | None = knob(None, why="whose the odometry port's lines are when the ranges name tags "
                                          "(None: the followed tag, else the first of tags, else the first seen)")
    tag_silent_s: float = knob(5.0, lo=0.0, hi=86400.0, why="a tag without a range this long while the stream "
                                                            "goes on is said and counted (0: never)")
    # `--format auto`: bytes looked at before saying that no known format was found.
    sniff_bytes: int = knob(4096, lo=64, hi=1 << 20, why="how long auto-detection waits before reporting")
    # A stream that gave no range in this many bytes is reported while it runs (no silent zeros).
    silent_bytes: int = knob(8192, lo=256, hi=1 << 24, why="how long a rangeless stream runs unreported")
    # Records per second assumed for a raw capture (it has no arrival stamps).
    latency_samples: int = knob(100_000, lo=100, hi=10_000_000, why=(
        "the summary's latency percentiles are over the newest this many poses per estimator: "
        "a list of every latency grew without bound on a long run"))
    capture_rate_hz: float = knob(10.0, lo=0.0, lo_open=True, hi=10000.0, why="time base of raw captures")
    max_line_bytes: int = knob(1024, lo=16, hi=1 << 20,
                               why="a 'line' longer than this without a newline is garbage")
    # first retry delay after an unplug; doubles per failure
    reconnect_backoff_s: float = knob(0.05, lo=0.0, lo_open=True, hi=60.0, why="0 spins on a missing device")
    reconnect_backoff_max_s: float = knob(1.0, lo=0.0, lo_open=True, hi=600.0, why="the retry delay doubles up to this: a replugged device is back within it")
    # serial read timeout: bounds how late a stop request is seen
    read_timeout_s: float = knob(0.05, lo=0.0, lo_open=True, hi=2.0,
                                 why="over 2 s a Ctrl-C is no longer seen within the promised 2 s")
    odom_max_dt_s: float = knob(1.0, lo=0.0, lo_open=True, hi=3600.0,
                                why="VEL intervals longer than this are not integrated (a gap)")
    init_delay_s: float = knob(0.3, lo=0.0, hi=10.0, why="DWM1001 --init: wait after '\\r\\r' before 'lec\\r'")
    # A device that sends nothing parseable must not fill the disk: after this many bytes in
    # a row with no event decoded, raw chunks are no longer recorded until an event decodes.
    max_garbage_record_bytes: int = knob(1_000_000, lo=0, why=(
        "a garbage stream's recording grew without bound"))
    # A device absent at start is waited for like a mid-run unplug, up to this long (0: fail at once).
    start_wait_s: float = knob(10.0, lo=0.0, hi=86400.0, why=(
        "a device absent at start exited at once while a mid-run unplug was retried"))
    # The live view (`--viewer`): what it is sent, so a modest machine's browser keeps up.
    viewer_trail: int = knob(1200, lo=2, hi=100000, why="trail points per estimator (at viewer_trail_step_s: "
                                                         "1200 = the last 2 min); redrawn whole, so bounded")
    viewer_trail_step_s: float = knob(0.1, lo=0.0, hi=60.0, why="one trail point per this much time")
    viewer_trail_hz: float = knob(2.0, lo=0.1, hi=50.0, lo_open=False, why="trail redraws per second")
    viewer_pose_hz: float = knob(5.0, lo=0.1, hi=100.0, why="pose, ellipse and series samples per second")
    viewer_grpc_port: int = knob(9876, lo=1, hi=65535, why="rerun's log server (the browser connects to it)")
    viewer_web_port: int = knob(9090, lo=1, hi=65535, why="the web viewer's files")
    viewer_memory_limit: str = knob("256MB", why="rerun's server buffer for late viewers; the oldest data is dropped beyond it")


def live_knob_problem(live: LiveConfig, changed) -> str | None:
    """The first of the ``changed`` settings outside its knob's range: options in a source name
    (`capture:F?rate=1e300`) skip the config loader, so they are checked here by the same rule."""
    import dataclasses
    import math

    from rosam.core.knob import check_value

    names = {"capture_rate_hz": "rate"}
    for f in dataclasses.fields(live):
        if f.name in changed:
            value = getattr(live, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                return f"option {names.get(f.name, f.name)} must be finite, got {value!r}"
            problem = check_value(f.metadata, value, f.name)
            if problem:
                return problem.replace(f"config key '{f.name}'", f"option {names.get(f.name, f.name)} "
                                       f"([live] {f.name})")
    return None
