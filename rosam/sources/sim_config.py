"""Settings of the seeded simulator: the ``[sim]`` section of the configuration.

A named scenario (``sim:NAME``) overrides some of these fields, and ``?key=value`` options
override the scenario's; everything else comes from this section. Defaults describe the
seed's simulation: four anchors on a 5 m square, an S-shaped drive, 10 Hz odometry,
20 Hz ranges per anchor with 0.08 m Gaussian noise.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rosam.core.knob import check_value, knob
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

    max_events: int = knob(10_000_000, lo=1, hi=10**9, why=(
        "duration_s x (odom_rate + n_anchors x range_rate) above this is refused before anything "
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
