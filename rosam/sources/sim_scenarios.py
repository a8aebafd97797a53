"""Named simulator scenarios: ``sim:NAME`` is ``SimConfig`` with these fields overridden.

Each exists because it exercises a case a real deployment has (the README's scenario table);
the regression suite runs several of them.
"""
from __future__ import annotations

# name -> (one-line description, overrides of SimConfig fields)
SCENARIOS: dict[str, tuple[str, dict]] = {
    "default": ("the seed's setup: 4 anchors on a 5 m square, S-shaped figure-eight over and round "
                "them, 120 s, 10 Hz odometry, 20 Hz ranges per anchor, 0.08 m noise", {}),
    "nlos": ("default plus 5 % non-line-of-sight outliers, +1..+5 m, anchors unknown",
             {"nlos_rate": 0.05, "nlos_min": 1.0, "nlos_max": 5.0, "known_anchors": False}),
    "dropouts": ("default with 30 % of ranges missing and 3 s outages of single anchors",
                 {"dropout": 0.3, "burst_rate": 0.02, "burst_s": 3.0}),
    "bias": ("default with miscalibrated ranges: measured = 1.05 * true + 0.3 m",
             {"range_scale": 1.05, "range_offset": 0.3}),
    # Ranges alone with unknown anchors and no odometry leave nothing to anchor the first
    # poses to; the deployed ranges-only case is a surveyed set of anchors, so that is this one.
    "noodom": ("default without odometry: ranges only, anchors surveyed to 0.1 m",
               {"odometry": False, "known_anchors": True, "known_sigma": 0.1}),
    "loop": ("two laps of a rounded square round 4 anchors on a 20 m square, 0.8 m/s, 240 s",
             {"trajectory": "loop", "field_size": 20.0, "margin": 3.0, "speed": 0.8, "duration_s": 240.0}),
    "lawnmower": ("two laps of lawnmower lanes over 4 anchors on a 20 m square, 1 m/s, 340 s",
                  {"trajectory": "lawnmower", "field_size": 20.0, "margin": 2.0, "speed": 1.0,
                   "duration_s": 340.0}),
    "random": ("two laps through 10 random waypoints among 6 random anchors in a 20 m field, 0.8 m/s, 300 s",
               {"trajectory": "random", "layout": "random", "n_anchors": 6, "field_size": 20.0,
                "margin": 2.0, "speed": 0.8, "waypoints": 10, "duration_s": 300.0}),
    "known": ("default with anchors surveyed beforehand to 0.1 m (known_anchors in the metadata)",
              {"known_anchors": True, "known_sigma": 0.1}),
    "long": ("19330 s (ten times Plaza1): lawnmower on a 30 m square at 1 m/s, 4 anchors at "
             "0.5 Hz each (~39k ranges, 193k odometry), streamed lazily",
             {"trajectory": "lawnmower", "field_size": 30.0, "margin": 3.0, "speed": 1.0,
              "duration_s": 19330.0, "range_rate": 0.5}),
    "slip": ("loop with lateral slip: the body moves sideways at 0.2 x its forward speed "
             "(11 deg sideslip), and the odometry reports it (dy)",
             {"trajectory": "loop", "field_size": 20.0, "margin": 3.0, "speed": 0.8, "duration_s": 240.0,
              "lateral_slip": 0.2}),
    "crab": ("loop on a holonomic platform: the heading stays put while the path turns, so the robot "
             "drives sideways and backwards (crab motion, odometry dx, dy)",
             {"trajectory": "loop", "field_size": 20.0, "margin": 3.0, "speed": 0.8, "duration_s": 240.0,
              "holonomic": True}),
    "oneanchor": ("a single unknown anchor in the middle of a 10 m field, S-shaped drive at 0.5 m/s, 180 s",
                  {"n_anchors": 1, "layout": "grid", "field_size": 10.0, "margin": 2.0, "speed": 0.5,
                   "duration_s": 180.0}),
    "sparse": ("sparse ranges to surveyed anchors: lawnmower on a 30 m square at 1 m/s for 600 s, one "
               "range per anchor every 10 s, anchors known to 0.3 m, 0.25 m noise, 5 % NLOS",
               {"trajectory": "lawnmower", "field_size": 30.0, "margin": 3.0, "speed": 1.0,
                "duration_s": 600.0, "range_rate": 0.1, "known_anchors": True, "known_sigma": 0.3,
                "range_sigma": 0.25, "nlos_rate": 0.05}),
    "rangeonly": ("ranges only, no odometry, a tag at 1 m/s on an S-shaped figure-eight over 4 anchors "
                  "surveyed to 0.05 m on a 10 m square, 10 Hz per anchor, 0.05 m noise",
                  {"odometry": False, "known_anchors": True, "known_sigma": 0.05, "field_size": 10.0,
                   "margin": 1.5, "speed": 1.0, "range_rate": 10.0, "range_sigma": 0.05}),
    # A stand-in for a DWM1001 kit in a room (the issue-10 live case): four anchors in the
    # corners of a 12 x 9 m room (`rosam sim-device --format dwm1001` writes them at 2 m and
    # the tag at 0.3 m), the tag walked round a figure-eight inside it at 0.8 m/s, the
    # module's 10 Hz rounds, its typical noise, anchors as configured in the device.
    "dwm1001": ("a DWM1001 kit stand-in: ranges only, no odometry, 4 anchors in the corners of a 12 x 9 m "
                "room known to 0.05 m, a tag walked at 0.8 m/s on a figure-eight inside it, 2 laps, "
                "10 Hz rounds, 0.08 m noise",
                {"odometry": False, "known_anchors": True, "known_sigma": 0.05, "field_size": 12.0,
                 "field_size_y": 9.0, "margin": 0.0, "speed": 0.8, "duration_s": 116.0,
                 "range_rate": 10.0, "range_sigma": 0.08}),
}


def list_scenarios() -> dict[str, str]:
    return {name: desc for name, (desc, _) in SCENARIOS.items()}
