"""Settings of the sliding-window iSAM2 smoother, one table per concern ([rosam.window],
[rosam.range], [rosam.odometry], [rosam.startup], [rosam.anchors], [rosam.anchor_init],
[rosam.refine]). Every threshold a heuristic needs is named here with the failure it
prevents; the measurements behind the defaults are in the commit history. Importing this
does not import gtsam."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rosam.core.knob import knob

_POS: dict[str, Any] = dict(lo=0.0, lo_open=True, hi=math.inf, hi_open=True)  # > 0 and finite
_NONNEG: dict[str, Any] = dict(lo=0.0, hi=math.inf, hi_open=True)  # >= 0 and finite


@dataclass
class WindowConfig:
    lag_s: float = knob(10.0, **_POS, why="poses older than this are marginalised: bounds the cost "
                        "of an update on a log of any length")
    full_isam2: bool = knob(False, why="keep every pose (no marginalisation, lag ignored): a "
                            "reference for benchmarks; the update cost then grows with the log")
    keyframe_s: float = knob(0.5, **_POS, why="a pose variable every keyframe_s of data: odometry "
                             "between is composed into one factor, so the graph grows by time, "
                             "not by odometry rate")
    keyframe_m: float = knob(2.0, **_POS, why="... or every keyframe_m driven, whichever first: a "
                             "fast robot keeps its range geometry")
    odometry_only_wait_s: float = knob(5.0, **_NONNEG, why="a keyframe that brings only its "
                                       "odometry waits up to this long (at most half the lag) for "
                                       "a range before the solver takes it: its pose is the "
                                       "odometry's either way, and an update that adds nothing "
                                       "else costs as much as one that does (0: every keyframe; "
                                       "full_isam2 solves every keyframe)")
    relinearize_threshold: float = knob(0.05, **_POS, why="iSAM2 relinearises a variable that "
                                        "moved more than this")
    relinearize_skip: int = knob(1, lo=1, hi=100, why="relinearisation checked every N updates; "
                                 "1 keeps the online map accurate (where there is no refine)")
    cov_every: int = knob(10, lo=1, hi=10000, why="the latest keyframe's marginal (and the "
                          "anchors') recomputed every N updates, predicted by odometry between: "
                          "keeps estimate() cheap")
    recovery_pose_sigma_xy: float = knob(0.3, **_POS, why="the prior on the oldest pose when "
                                         "the window is rebuilt after a solver failure (m)")
    recovery_pose_sigma_theta: float = knob(0.05, **_POS, why="... its heading sigma (rad)")


@dataclass
class RangeConfig:
    sigma: float = knob(0.5, **_POS, why="range noise (m) of a range that states none "
                        "(z = scale * distance + offset + noise) until the data's estimate is in "
                        "(sigma_from_data), or always with sigma_from_data = report / off. "
                        "Chosen on Plaza: its refined residuals leave 0.53 m, and 0.3 m / 1.0 m cost "
                        "4 / 31 cm of online ATE on Plaza2")
    sigma_from_data: str = knob("use", choices=("use", "report", "off"), why="the noise of "
                                "ranges that state none, from the data (range_noise.py: the gate's "
                                "innovations and the update's residuals): use it for new ranges (a "
                                "constant is one ranger's noise: UWB's 0.1 m weighed as Plaza's 0.5 m "
                                "wastes it), only report it (stats range_sigma_estimate_m), or neither")
    sigma_window: int = knob(300, lo=30, hi=10 ** 6, why="latest accepted innovations the estimate "
                             "is the robust scale of: long enough for a stable MAD, short enough to "
                             "follow a ranger whose noise changes")
    near_field: bool = knob(True, why="a range shorter than a few times the estimate's position "
                            "uncertainty is far from linear (passing over an anchor the bearing "
                            "flips): its sigma gains the second-order term sigma_t^4 / (2 d^2) of "
                            "the tangential variance sigma_t^2, so the pass cannot fold the track "
                            "round the anchor")
    sigma_min: float = knob(0.03, **_POS, why="floor of the estimate (m): UWB ranges are no better "
                            "than a few cm, and a MAD of quantised or repeated ranges can be 0")
    sigma_max: float = knob(5.0, **_POS, why="ceiling of the estimate (m)")
    stated_factor_max: float = knob(100.0, lo=1.0, hi=1e6, why="the data's factor on a stated sigma "
                                    "(its real noise over its statement) is kept within [1/this, this]: "
                                    "a statement off by more is not a statement of this ranger")
    robust_kernel: str = knob("huber", choices=("huber", "tukey", "cauchy", "none"),
                              why="bounds the pull of NLOS ranges the gate lets through")
    robust_k: float = knob(1.345, **_POS, why="kernel width in sigmas")
    calibrate: bool = knob(True, why="estimate a range scale and offset (uncalibrated UWB reads "
                           "a few % long and tenths of a metre off)")
    per_anchor_calibration: bool = knob(False, why="one (scale, offset) per anchor instead of one "
                                        "for the ranger")
    scale_prior_sigma: float = knob(0.2, **_POS, why="weak prior on the scale at 1")
    offset_prior_sigma: float = knob(1.0, **_POS, why="weak prior on the offset at 0 (m)")
    scale_sigma_native: float = knob(0.004, lo=0.0, hi=1.0, why="the window's range factors switch "
                                     "from the joint calibrated CustomFactor (a Python callback per "
                                     "linearisation) to native ones on z / s once the scale's marginal "
                                     "sigma is below this, for ranges as noisy as sigma (in proportion "
                                     "for a ranger the data shows tighter: a held scale counts as exact, "
                                     "and 0.3 % off on an 80 m field with 0.08 m ranges it bent the map "
                                     "0.19 m): a scale held outside the graph cannot follow the "
                                     "scale-geometry valley from the start-up batch's first guess; "
                                     "1 or more: native from the start")
    bias_tie_sigma: float = knob(1e-4, **_POS, why="the tie b' = b / s at the switch to native "
                                 "ranges (m): tight, it is an identity, not a measurement")
    scale_history: int = knob(20000, lo=100, hi=10 ** 8, why="latest ranges the window's scale is "
                              "re-fitted on (scale.py): bounds memory and time on a live source")
    rescale_tol_m: float = knob(0.05, **_POS, why="rebuild the window at a re-fitted scale when it "
                                "moves the longest range by more than this (m): its native range "
                                "factors hold the scale they were made with")
    refit_backoff: int = knob(32, lo=1, hi=100000, why="once the scale has settled its re-fit comes "
                              "up to this many times less often")
    refit_iterations: int = knob(3, lo=1, hi=100, why="Gauss-Newton iterations of a re-fit")


@dataclass
class OdometryConfig:
    # Variance grows with the motion (a random walk per metre and per radian), so composing
    # N small steps gives the same noise as one big one. An event's own covariance wins.
    sigma_xy_per_sqrt_m: float = knob(0.02, **_NONNEG, why="position noise per sqrt(metre)")
    sigma_theta_per_sqrt_m: float = knob(0.01, **_NONNEG, why="heading noise per sqrt(metre)")
    sigma_theta_per_sqrt_rad: float = knob(0.05, **_NONNEG, why="heading noise per sqrt(radian)")
    sigma_floor: float = knob(1e-3, **_POS, why="keeps a standing robot's factor definite")
    random_walk_sigma: float = knob(1.0, **_POS, why="without odometry: motion prior between "
                                    "poses (m / sqrt(s))")
    random_walk_theta_sigma: float = knob(0.1, **_POS, why="... its heading part (rad / sqrt(s))")
    accel_sigma: float = knob(1.0, **_POS, why="without odometry: the tag's acceleration, white "
                              "noise (m/s^2 per sqrt(Hz)), the constant-velocity prior between three "
                              "keyframes: a walker or a slow vehicle turns at well under 1 m/s^2; a "
                              "velocity taken from the two newest keyframes instead is their noise "
                              "over 0.1 s (sim:dwm1001: median 0.10 m, and a tighter random walk "
                              "than 1 m/sqrt(s) diverged)")
    range_only_keyframe_s: float = knob(0.1, **_POS, why="without odometry a keyframe closes "
                                        "every range_only_keyframe_s and carries that interval's "
                                        "ranges: nothing carries the pose between keyframes, so a "
                                        "long interval makes the online pose trail a moving tag")
    no_odometry_after_s: float = knob(2.0, **_POS, why="ranges this long without odometry: the "
                                      "stream has none (random-walk poses), or pending ranges "
                                      "hang on the last pose instead of waiting")


@dataclass
class StartupConfig:
    # No start pose but 3+ known anchors: the position from the first ranges, the heading
    # from the first metres of motion.
    window_s: float = knob(2.0, **_POS, why="ranges collected for the start fix (s)")
    range_sigma: float = knob(0.1, **_POS, why="floor of the start fix's uncertainty (m)")
    fix_max_wait_s: float = knob(30.0, **_POS, why="no fix this long (anchors out of reach): start at "
                             "the anchors' centroid")
    heading_sigma: float = knob(3.14159, **_POS, why="the start heading's prior: uninformative")
    place_heading_sigma: float = knob(0.1, **_POS, why=(
        "several robots: a robot with no stated start joins the window once its ranges to the "
        "mapped anchors fix its heading this well (rad; an angle, so one value for a room and a "
        "kilometre field; 0.1 rad puts a sensor 10 m out 1 m off, which the window's ranges then "
        "correct)"))
    heading_after_m: float = knob(1.5, **_POS, why="the heading search waits for this much motion: "
                                  "less does not fix it")
    provisional_heading_after_m: float = knob(0.5, **_POS, why="a provisional heading from this "
                                              "much motion keeps the online estimate headed "
                                              "right meanwhile")
    start_check_sigmas: float = knob(5.0, **_POS, why="a stated start pose among 3+ known anchors "
                                     "is checked against their ranges after heading_after_m of "
                                     "motion: a turn or shift beyond this many sigmas of that fit "
                                     "(range noise from its own residuals) contradicts it; the "
                                     "anchors' start is taken and the stated one kept as a weak "
                                     "prior")
    first_pose_sigma_xy: float = knob(0.01, **_POS, why="gauge: the first pose is the frame")
    first_pose_sigma_theta: float = knob(0.01, **_POS, why="gauge heading")
    min_anchors: int = knob(3, lo=1, hi=1000, why="the start-up batch waits for this many fixed "
                            "anchors (fewer leave the map's shape free)")
    max_wait_s: float = knob(60.0, **_POS, why="... or this long with at least one")
    calib_free_straightness: float = knob(0.1, lo=0.0, hi=1.0, why="hold the calibration at its "
                                          "prior mean while the path's straightness (sqrt of the "
                                          "eigenvalue ratio of the keyframe positions) is below "
                                          "this: along a line scale and offset trade against "
                                          "the anchors' distances and the window drifts into a "
                                          "wrong basin; released once the path bends; 0: never held")
    calib_hold_sigma: float = knob(1e-3, **_POS, why="sigma of the hold")
    max_batch_linearisations: int = knob(50000, lo=1, hi=10 ** 9, why="work budget of the "
                                         "start-up batch and its restarts, in linearisations "
                                         "of a Python factor (LM iterations x factors, a native "
                                         "one counted at its cost, 1/16; best so far "
                                         "kept): with many anchors one process() call stalled "
                                         "for seconds; a budget of work, not of wall time, gives "
                                         "every machine the same result")
    offset_starts: tuple = knob((-1.0, 1.0), why="the start-up batch is also started from anchors "
                                "multilaterated on ranges corrected by these offsets (in offset "
                                "prior sigmas); the lowest robust cost wins: the initialiser's "
                                "uncorrected fit can lead to a neighbouring basin")


@dataclass
class AnchorsConfig:
    init_sigma_floor: float = knob(0.5, **_POS, why="floor of a new anchor's prior sigma (m)")
    init_cov_inflation: float = knob(4.0, lo=1.0, hi=1e6, why="the initialiser's covariance times "
                                     "this: it fits uncalibrated ranges over dead reckoning, so "
                                     "its covariance is optimistic")
    max_entries_per_update: int = knob(4, lo=1, hi=100000, why="anchors that may join the window "
                                       "in one update: bounds one process() call with many "
                                       "anchors (the rest join at the next keyframes)")
    max_solves_per_keyframe: int = knob(8, lo=1, hi=100000, why="multilaterations of buffered "
                                        "anchors per keyframe (the rest wait for the next): bounds "
                                        "one process() call with many anchors")
    gate_sigma: float = knob(4.0, **_POS, why="innovation gate |y| / sqrt(S) before a range "
                             "factor is added: NLOS ranges")
    gate_after_s: float = knob(5.0, **_NONNEG, why="gate an anchor only once it has been in the "
                               "graph this long (its first estimate is rough)")
    gate_lockout: int = knob(8, lo=1, hi=100000, why="after this many consecutive rejections of "
                             "one anchor a range is let through: a run of rejections means the "
                             "estimate, not the ranges, is off")
    recheck: bool = knob(True, why="re-test an anchor whose ranges the gate keeps rejecting "
                         "against a fresh multilateration: repairs a wrong start (a mirror image "
                         "fixed from a straight path)")
    recheck_window: int = knob(20, lo=8, hi=100000, why="latest ranges whose gate decisions are "
                               "counted")
    recheck_evidence: int = knob(150, lo=8, hi=100000, why="latest ranges the fresh fit is made on")
    recheck_reject_fraction: float = knob(0.5, lo=0.0, hi=1.0, why="re-check when this fraction "
                                          "of the window was rejected")
    recheck_chi2: float = knob(12.0, **_POS, why="the fresh fit must beat the current anchor by "
                               "this likelihood-ratio margin")
    recheck_max_inliers: float = knob(0.5, lo=0.0, hi=1.0, why="move only when fewer than this "
                                      "fraction of the ranges fit the current anchor: NLOS "
                                      "outliers make a correct anchor lose some, never most")
    recheck_min_inliers: float = knob(0.6, lo=0.0, hi=1.0, why="... and at least this fraction fit "
                                      "the fresh one")
    recheck_max_sigma_m: float = knob(1.0, **_POS, why="... and the fresh fit is this well fixed")
    recheck_min_move_sigmas: float = knob(3.0, **_NONNEG, why="... and it lies this many range "
                                          "sigmas away (else it is the same anchor)")


@dataclass
class AnchorInitConfig:
    """The robust multilateration that fixes an anchor from data (anchor_init.py)."""

    min_ranges: int = knob(12, lo=3, hi=100000, why="ranges before trying: 3 fix a point, more "
                           "out-vote outliers")
    min_baseline_sigmas: float = knob(8.0, **_NONNEG, why="the robot must have moved this many "
                                      "range sigmas (the fit's own noise scale) while ranging: a "
                                      "standing robot only says 'somewhere on a circle'")
    max_window: int = knob(150, lo=8, hi=100000, why="ranges kept per anchor; when full the older "
                           "half is thinned by two (old baseline kept at bounded cost)")
    recompute_every: int = knob(5, lo=1, hi=100000, why="re-solve after this many new ranges")
    max_backoff: int = knob(4, lo=1, hi=1000, why="each unresolved solve stretches the interval "
                            "by 1.5x up to this x recompute_every: a robot that never turns "
                            "does not pay a solve every few ranges")
    resolve_chi2: float = knob(12.0, **_POS, why="likelihood ratio a mirror / competitor must "
                               "lose by before the anchor is fixed")
    max_sigma_sigmas: float = knob(4.0, **_POS, why="the fit's worst one-sigma, in range sigmas (its "
                                   "geometry's dilution of precision), must be below this")
    max_extent_sigmas: float = knob(3.0, **_POS, why="... and its cost valley no longer, in range "
                                    "sigmas: from a short arc the covariance alone is too optimistic")
    rescale_ratio: float = knob(1.5, lo=1.0, hi=1e6, why="a fit whose robust residual spread is off "
                                "the scale it was made with by more than this factor (either way) is "
                                "made again at its own spread: the ranges' noise is the data's, not "
                                "the configured or stated one")
    min_inlier_fraction: float = knob(0.6, lo=0.0, hi=1.0, why="fewer inliers: not trusted yet")
    scale_sigma: float = knob(0.05, **_NONNEG, why="an uncalibrated range scale's one sigma: its "
                              "effect on the anchor (radial) is added to the covariance")
    stated_sigma_z: float = knob(4.0, **_NONNEG, why="when the ranges state their sigma, a fit "
                                 "whose robust residual spread is this many standard errors off it "
                                 "(either way) shows the statement wrong: it is reported, and the "
                                 "ranges are weighed by the data's spread instead (0 = never "
                                 "reported)")


@dataclass
class RefineConfig:
    keep_history: bool = knob(True, why="keep every factor's record for refine (finite sources "
                              "only: a live one keeps none, so memory stays flat)")
    method: str = knob("alternating", choices=("alternating", "custom"), why="alternating: "
                       "native range factors on corrected ranges alternated with a closed-form "
                       "calibration, the scale stepped along its profile (the same cost, much "
                       "faster); the start-up batch too, its winning start finished by the joint "
                       "model's LM; custom: one joint solve with the calibrated Python factor, to "
                       "check it against")
    max_outer: int = knob(12, lo=1, hi=1000, why="alternations")
    max_iterations: int = knob(100, lo=1, hi=100000, why="LM iterations per solve (also the "
                               "start-up batch)")
    max_linearisations: int = knob(2_000_000, lo=1, hi=10 ** 12, why="work budget of the "
                                   "whole batch, in factor linearisations (LM iterations x "
                                   "factors, summed over the alternations; best so far kept): "
                                   "stops at the same point on any machine, so the refined "
                                   "figures do not depend on its speed. Every regression case "
                                   "finishes within it: the most, sim:random with 20 % NLOS, "
                                   "spends 0.62 M, Plaza1 0.16 M (stats.refine_linearisations); "
                                   "a pathological log stops at about 3x that")
    max_s: float = knob(0.0, lo=0.0, hi=math.inf, why="wall-time safety net (s; 0: none, the "
                        "default): at the limit the best estimate so far is kept. Where it "
                        "stops depends on the machine's speed and load, so the refined "
                        "figures do too: max_linearisations is the deterministic bound")


@dataclass
class SmootherConfig:
    window: WindowConfig = field(default_factory=WindowConfig)
    range: RangeConfig = field(default_factory=RangeConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    startup: StartupConfig = field(default_factory=StartupConfig)
    anchors: AnchorsConfig = field(default_factory=AnchorsConfig)
    anchor_init: AnchorInitConfig = field(default_factory=AnchorInitConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
