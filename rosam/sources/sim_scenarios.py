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
    # Kinds of held-out data (issue 22): each stands for a kind of public range-aided log the
    # project is judged on but does not have, so a fix is checked on more than Plaza's scale.
    "room": ("a small room: 4 UWB anchors in the corners of a 2.4 m square, 15 min of figure-eight laps "
             "inside it at 0.25 m/s, wheel odometry, 7.8 Hz of ranges in all stating 0.1 m (true 0.05 m), "
             "no anchor knowledge, no start pose",
             {"field_size": 2.4, "margin": 0.0, "speed": 0.25, "duration_s": 900.0, "range_rate": 1.95,
              "range_sigma": 0.05, "stated_sigma": 0.1, "start_pose_known": False,
              "odom_heading_noise": 0.1, "odom_heading_scale": 1.03, "odom_heading_per_m": 0.05}),
    "acoustic": ("an acoustic field: 4 beacons on an 800 m square, a vehicle on lawnmower lanes at 1.5 m/s "
                 "for an hour, one range per beacon every 40 s, heavy-tailed (Student-t, 3 dof, 3 m scale, "
                 "10 % multipath up to +20 m) but stating 0.75 m, odometry stating its covariance",
                 {"trajectory": "lawnmower", "field_size": 800.0, "margin": 100.0, "speed": 1.5,
                  "duration_s": 3600.0, "range_rate": 0.025, "range_sigma": 3.0, "range_tail_dof": 3.0,
                  "nlos_rate": 0.1, "nlos_min": 2.0, "nlos_max": 20.0, "stated_sigma": 0.75,
                  "odom_rate": 1.0, "odom_dist_noise": 0.01, "odom_heading_noise": 0.01,
                  "odom_heading_per_m": 0.0001, "odom_heading_floor": 0.0001, "odom_states_cov": True}),
    "survey": ("a survey: 50 beacons at random on a 400 m field, each known to 2 m (priors), a vehicle on "
               "lawnmower lanes at 1.5 m/s ranging a beacon only within 40 m, so each about once or "
               "twice, 1 m noise stated as 0.1 m, its navigation stating its covariance (as a PyFG or INS log does)",
               {"trajectory": "lawnmower", "layout": "random", "n_anchors": 50, "field_size": 400.0,
                "margin": 20.0, "speed": 1.5, "duration_s": 1900.0, "range_rate": 0.025, "max_range": 40.0,
                "range_sigma": 1.0, "stated_sigma": 0.1, "known_anchors": True, "known_sigma": 2.0,
                "odom_rate": 5.0, "odom_dist_noise": 0.01, "odom_heading_noise": 0.01,
                "odom_heading_per_m": 0.0002, "odom_heading_floor": 0.0002, "odom_states_cov": True}),
    "precise": ("near-perfect odometry and one anchor: wheel odometry 20x better than the default, stating "
                "its covariance, an S-shaped drive at 0.5 m/s round one unknown UWB anchor (0.1 m noise) "
                "in a 10 m field, 180 s",
                {"n_anchors": 1, "layout": "grid", "field_size": 10.0, "margin": 2.0, "speed": 0.5,
                 "duration_s": 180.0, "range_sigma": 0.1, "odom_dist_noise": 0.0025,
                 "odom_dist_floor": 0.0001, "odom_heading_noise": 0.0025, "odom_heading_per_m": 0.001,
                 "odom_heading_floor": 0.0001, "odom_states_cov": True}),
    # Several robots and tags (issue 23). Robot A starts where its start pose says; the others'
    # starts are not stated, so an estimator places them from ranges to the anchors and to A.
    "multirobot": ("3 robots, each on its own S-shaped figure-eight (one transposed, one turned, shrunk, started "
                   "elsewhere) over 4 unknown anchors on a 10 m square, 0.5 m/s, 180 s, 10 Hz wheel odometry, "
                   "5 Hz ranges per anchor, 2 Hz ranges between each pair of robots up to 12 m, 0.08 m noise; "
                   "robot A's start pose stated, the others' not",
                   {"n_robots": 3, "field_size": 10.0, "margin": 1.0, "speed": 0.5, "duration_s": 180.0,
                    "range_rate": 5.0, "inter_robot_rate": 2.0, "inter_robot_max_range": 12.0}),
    # Tags tracked against one set of anchors (industrial UWB): sim:dwm1001 with four tags.
    "tags": ("4 tags walked at 0.8 m/s on figure-eights (each its own copy, started elsewhere) in a 12 x 9 m room, "
             "ranges only, no odometry, 4 anchors in the corners known to 0.05 m, 10 Hz rounds per tag, 0.08 m "
             "noise, 116 s, each tag's start stated",
             {"n_robots": 4, "odometry": False, "known_anchors": True, "known_sigma": 0.05, "field_size": 12.0,
              "field_size_y": 9.0, "margin": 0.0, "speed": 0.8, "duration_s": 116.0, "range_rate": 10.0,
              "range_sigma": 0.08, "all_starts_known": True}),
    "pessimistic": ("default with a pessimistic statement: ranges of 0.05 m noise stating 0.5 m",
                    {"range_sigma": 0.05, "stated_sigma": 0.5}),
}


def list_scenarios() -> dict[str, str]:
    return {name: desc for name, (desc, _) in SCENARIOS.items()}
