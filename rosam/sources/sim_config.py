"""Settings of the seeded simulator: the ``[sim]`` section of the configuration.

A named scenario (``sim:NAME``) overrides some of these fields, and ``?key=value`` options
override the scenario's; everything else comes from this section. Defaults describe the
seed's simulation: four anchors on a 5 m square, an S-shaped drive, 10 Hz odometry,
20 Hz ranges per anchor with 0.08 m Gaussian noise.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

from rosam.core.errors import SourceError
from rosam.core.knob import check_value, knob
from rosam.sources.sim_paths import FAMILIES
from rosam.sources.sim_scenarios import SCENARIOS

LAYOUTS = ("square", "grid", "random")
TRAJECTORIES = ("s", "zigzag", "loop", "lawnmower", "random")  # sim_paths.FAMILIES
SCENARIO_NAMES = tuple(SCENARIOS)  # so the loader can check [sim] scenario


@dataclass
class SimConfig:
    scenario: str = knob("default", choices=SCENARIO_NAMES, why="used when the source is plain `sim`")
    seed: int = knob(0, lo=0, hi=2**63 - 1, why="every random stream of the run is drawn from this: same seed, same events")
    duration_s: float = knob(120.0, lo=0.0, lo_open=True, hi=1e7, why="length of the simulated run (s)")

    # anchors, placed in the field [0, field_size] x [0, field_size_y]
    n_anchors: int = knob(4, lo=1, hi=1000, why="anchors in the field")
    layout: str = knob("square", choices=LAYOUTS, why="square: evenly round the field's edge (4 -> corners); grid; random")
    field_size: float = knob(5.0, lo=0.0, lo_open=True, hi=1e5, why="m, along x")
    field_size_y: float = knob(0.0, lo=0.0, hi=1e5, why="the field's extent along y (m): a room is "
                               "rarely square; 0: field_size (a square field)")

    # trajectory: the robot laps a closed path (see sim_paths.py)
    trajectory: str = knob("s", choices=TRAJECTORIES, why="s | zigzag | loop | lawnmower | random")
    margin: float = knob(1.0, lo=0.0, hi=1e5, why="how far the path reaches beyond the anchors (m)")
    speed: float = knob(0.4, lo=0.0, lo_open=True, hi=100.0, why="cruise speed (m/s)")
    max_turn_rate: float = knob(1.0, lo=0.0, lo_open=True, hi=100.0, why="rad/s; the robot slows down in turns tighter than speed/this")
    whole_laps: bool = knob(True, why="adjust the speed (at most +25 %) so the run ends where it started")
    lanes: int = knob(0, lo=0, hi=1000, why="lawnmower lanes (0: 6)")
    waypoints: int = knob(8, lo=2, hi=1000, why="random family: number of random waypoints")

    # platform: how the body is oriented on the path (both off: a differential drive, heading
    # along the path, no sideways motion; the seed's robot and every stream before these existed)
    lateral_slip: float = knob(0.0, lo=-2.0, hi=2.0, why=(
        "body-y velocity as a fraction of the forward speed (a constant sideslip, atan of it: a skid, "
        "a current): the heading is turned away from the direction of travel and odometry reports dy"))
    holonomic: bool = knob(False, why=(
        "the heading stays at the path's first direction while the path turns (an omnidirectional base, "
        "a vessel holding its heading): the robot crabs sideways and backwards, odometry reports dx, dy"))

    # wheel odometry: sigma = fraction * |motion| + floor, per odometry step (with slip or a
    # holonomic platform, the distance noise applies to dx and to dy, each with its own draw)
    odometry: bool = knob(True, why="odometry events at all (off: ranges only)")
    odom_rate: float = knob(10.0, lo=0.0, lo_open=True, hi=1000.0, why="Hz")
    odom_dist_noise: float = knob(0.05, lo=0.0, hi=10.0, why="fraction of the distance driven")
    odom_dist_floor: float = knob(0.001, lo=0.0, hi=10.0, why="m")
    odom_heading_noise: float = knob(0.05, lo=0.0, hi=10.0, why="fraction of the heading change")
    odom_heading_per_m: float = knob(0.02, lo=0.0, hi=10.0, why="rad per metre driven (wheel slip)")
    odom_heading_floor: float = knob(0.002, lo=0.0, hi=10.0, why="rad")
    odom_scale: float = knob(1.0, lo=0.0, lo_open=True, hi=10.0, why="reported distance = odom_scale * true (wheel radius error)")
    odom_heading_scale: float = knob(1.0, lo=-10.0, hi=10.0, why="reported heading change = this * true (track width error)")
    odom_states_cov: bool = knob(False, why=(
        "each odometry event states the covariance its noise was drawn with (a PyFG edge, a ROS "
        "twist covariance): an honest statement of the odometry's quality"))

    # ranges: measured = range_scale * true + range_offset + N(0, range_sigma) [+ NLOS bias]
    range_rate: float = knob(20.0, lo=0.0, lo_open=True, hi=1000.0, why="Hz per anchor, polled round-robin")
    range_sigma: float = knob(0.08, lo=0.0, hi=100.0, why="m")
    range_scale: float = knob(1.0, lo=0.0, lo_open=True, hi=10.0, why="measured = range_scale x true + range_offset: an uncalibrated ranger's scale")
    range_offset: float = knob(0.0, lo=-100.0, hi=100.0, why="m")
    max_range: float = knob(0.0, lo=0.0, hi=1e5, why="m; anchors farther than this give no range (0: no limit)")
    nlos_rate: float = knob(0.0, lo=0.0, hi=1.0, why="fraction of ranges with a non-line-of-sight positive bias")
    nlos_min: float = knob(1.0, lo=0.0, hi=1000.0, why="m, bias drawn uniformly in [nlos_min, nlos_max]")
    nlos_max: float = knob(5.0, lo=0.0, hi=1000.0, why="m")
    dropout: float = knob(0.0, lo=0.0, hi=1.0, why="probability that a range is missing")
    burst_rate: float = knob(0.0, lo=0.0, hi=100.0, why="dropout bursts per anchor per second (all of its ranges lost)")
    burst_s: float = knob(2.0, lo=0.0, lo_open=True, hi=1e5, why="mean burst length (s, exponential)")
    time_jitter_s: float = knob(0.0, lo=0.0, hi=10.0, why="std of the range stamp error (s), clipped at 4 sigma")
    range_tail_dof: float = knob(0.0, lo=0.0, hi=1000.0, why=(
        "heavy-tailed range noise: Student-t with this many degrees of freedom, scaled by range_sigma "
        "(acoustic multipath; 0: Gaussian)"))
    stated_sigma: float = knob(0.0, lo=0.0, hi=1000.0, why=(
        "the sigma every range states, as a device or a factor-graph file does (m; 0: none). Set "
        "below the real noise it is an optimistic statement, above it a pessimistic one"))

    # anchors known before the run (tape survey): positions are truth + N(0, known_sigma)
    known_anchors: bool = knob(False, why="the anchors are given to the estimators, each at truth + N(0, known_sigma) (a tape survey)")
    known_sigma: float = knob(0.1, lo=0.0, hi=1000.0, why="m")
    start_pose_known: bool = knob(True, why="the source states the robot's true start pose; off, "
                                  "the estimators start where a live run does, with none")
    start_heading_error: float = knob(0.0, lo=-7.0, hi=7.0, why="the stated start heading is the "
                                      "true one plus this (rad): a pose taken from a standing start")
    start_shift_error: float = knob(0.0, lo=-1e6, hi=1e6, why="the stated start position is the true "
                                    "one moved this far along x (m)")

    # several robots (or tags) in one field, sharing the anchors (sim_multi): robot 0 is the
    # robot described above; each other one has its own path (a transposed, turned, shrunk copy
    # started elsewhere on it), its own noise, and ranges between every pair
    n_robots: int = knob(1, lo=1, hi=100, why=(
        "robots (or tags) in the field; more than 1: events name their robot (A, B, C, ...), ground "
        "truth per robot. Option n_tags is the same: a tag is a robot without odometry"))
    inter_robot_rate: float = knob(0.0, lo=0.0, hi=100.0, why=(
        "ranges between each pair of robots (Hz per pair; 0: none), with the anchors' range noise, "
        "scale, offset, NLOS and dropouts"))
    inter_robot_max_range: float = knob(0.0, lo=0.0, hi=1e5, why=(
        "m; robots farther apart than this give no range to each other (0: no limit)"))
    all_starts_known: bool = knob(False, why=(
        "every robot's start pose is stated, not only the first robot's (start_pose_known); off, the "
        "others start unknown and must be placed from ranges"))

    max_events: int = knob(10_000_000, lo=1, hi=10**9, why=(
        "duration_s x (odom_rate + n_anchors x range_rate) x n_robots (+ the ranges between robots) above "
        "this is refused before anything "
        "is allocated: a run keeps about 100 bytes per event (truth, online poses, ranges for the "
        "metrics), so 1e7 events is about 1 GB; duration_s = 1e7 died of MemoryError"))


def knob_problem(cfg: SimConfig) -> str | None:
    """The first setting outside its knob's range (options given in a source name skip the
    config loader, so the simulator checks them here with the same rule)."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            return f"sim option '{f.name}' must be finite, got {value!r}"
        problem = check_value(f.metadata, value, f.name)
        if problem:
            return problem.replace(f"config key '{f.name}'", f"sim option '{f.name}' (or [sim] {f.name})")
    return None


# ---------------------------------------------------------------- options and checks


def _parse_value(key: str, tp, text: str):
    try:
        if tp is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if tp is int:
            return int(text)
        if tp is float:
            return float(text)
        return str(text)
    except ValueError:
        kind = {bool: "true or false", int: "an integer", float: "a number"}.get(tp, "a string")
        raise SourceError(f"sim option '{key}' must be {kind}, got '{text}'") from None


ALIASES = {"n_tags": "n_robots"}  # the field's words for a setting: tags are robots without odometry


def apply_options(cfg: SimConfig, options: dict[str, str]) -> SimConfig:
    """``?key=value`` pairs parsed to each field's type; unknown keys are a SourceError."""
    hints = typing.get_type_hints(SimConfig)
    names = [f.name for f in dataclasses.fields(SimConfig) if f.name != "scenario"]
    changes = {}
    for given, text in options.items():
        key = ALIASES.get(given, given)
        if key not in names:
            hint = " (choose the scenario as sim:NAME)" if key == "scenario" else ""
            raise SourceError(f"unknown sim option '{key}'{hint}; known: {', '.join(names + list(ALIASES))}, robot")
        changes[key] = _parse_value(given, hints[key], text)
    return dataclasses.replace(cfg, **changes)


def validate(cfg: SimConfig) -> None:
    def need(ok: bool, message: str) -> None:
        if not ok:
            raise SourceError(f"bad sim settings: {message}")

    need(cfg.layout in LAYOUTS, f"layout must be one of {', '.join(LAYOUTS)}, got '{cfg.layout}'")
    need(cfg.trajectory in FAMILIES, f"trajectory must be one of {', '.join(FAMILIES)}, got '{cfg.trajectory}'")
    problem = knob_problem(cfg)  # each value's own range (sim_config); the rest: how they combine
    need(problem is None, problem or "")
    need(cfg.n_anchors >= 1, "n_anchors must be at least 1")
    need(cfg.field_size > 0 and cfg.margin >= 0, "field_size must be > 0 and margin >= 0")
    need(cfg.duration_s > 0, "duration_s must be > 0")
    pairs = cfg.n_robots * (cfg.n_robots - 1) // 2
    n_events = cfg.duration_s * (cfg.n_robots * (cfg.odom_rate + cfg.n_anchors * cfg.range_rate)
                                 + pairs * cfg.inter_robot_rate)
    robots = f" for each of {cfg.n_robots} robots" if cfg.n_robots > 1 else ""
    need(n_events <= cfg.max_events, f"duration_s = {cfg.duration_s:g} makes {n_events:.3g} events "
         f"(odometry at {cfg.odom_rate:g} Hz, {cfg.n_anchors} anchor(s) at {cfg.range_rate:g} Hz{robots}), over "
         f"max_events = {cfg.max_events:g} (about 100 bytes each in memory)")
    need(cfg.speed > 0 and cfg.max_turn_rate > 0, "speed and max_turn_rate must be > 0")
    need(cfg.odom_rate > 0 and cfg.range_rate > 0, "odom_rate and range_rate must be > 0")
    need(min(cfg.odom_dist_noise, cfg.odom_dist_floor, cfg.odom_heading_noise,
             cfg.odom_heading_per_m, cfg.odom_heading_floor, cfg.range_sigma,
             cfg.time_jitter_s, cfg.known_sigma, cfg.burst_rate, cfg.max_range) >= 0,
         "noise levels, rates and max_range must be >= 0")
    need(0 <= cfg.nlos_rate <= 1 and 0 <= cfg.dropout <= 1, "nlos_rate and dropout must be in [0, 1]")
    need(0 <= cfg.nlos_min <= cfg.nlos_max, "need 0 <= nlos_min <= nlos_max")
    need(cfg.burst_s > 0, "burst_s must be > 0")
    need(cfg.range_scale > 0 and cfg.odom_scale > 0, "range_scale and odom_scale must be > 0")
    need(abs(cfg.lateral_slip) <= 2.0, "lateral_slip must be in [-2, 2] (a fraction of the forward speed)")
    need(not (cfg.holonomic and cfg.lateral_slip), "lateral_slip has no meaning on a holonomic platform")


def settings_for(arg: str | None, options: dict[str, str], base: SimConfig) -> tuple[str, SimConfig]:
    name = arg or base.scenario or "default"
    if name not in SCENARIOS:
        raise SourceError(f"unknown sim scenario '{name}'; known: {', '.join(SCENARIOS)}")
    try:
        cfg = dataclasses.replace(base, scenario=name, **SCENARIOS[name][1])
    except TypeError as e:  # a scenario naming a field that does not exist: a bug here
        raise SourceError(f"sim scenario '{name}' is broken: {e}") from None
    cfg = apply_options(cfg, options)
    validate(cfg)
    return name, cfg
