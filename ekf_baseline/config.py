"""Settings of the reference EKF, nested by concern (``[ekf.noise]``, ``[ekf.gate]``,
``[ekf.anchors]``, ``[ekf.survey]``, ``[ekf.consistency]``, ``[ekf.calibration]``, ``[ekf.start]``, ``[ekf.gauge]``,
``[ekf.numerics]``). Pure Python, so reading them needs no numpy.

Every row of the seed's parameter table is here: q_xy, q_theta, R (via range_sigma), the
anchor initial covariance, the Mahalanobis gate. Each field says which failure it prevents;
the measurements that chose a value are in the commit history and the README.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from rosam.core.knob import knob

INF = float("inf")


@dataclass
class NoiseConfig:
    """Process noise Q and range noise R."""

    # Time-based Q, per prediction step at predict_rate_hz (a step of length dt adds
    # q^2 dt rate): noise that does not come from the wheels (standing still, slip, timing).
    q_xy: float = knob(0.02, lo=0.0, hi=INF, hi_open=True, why="m per step: too small over-smooths, too large is jagged (seed 0.01-0.05)")
    q_theta: float = knob(0.002, lo=0.0, hi=INF, hi_open=True, why="rad per step: heading drift between range fixes (seed 0.01-0.1)")
    q_other: float = knob(1e-6, lo=0.0, hi=INF, hi_open=True, why="variance per step on every other entry: keeps P definite (seed)")
    predict_rate_hz: float = knob(20.0, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="the rate the q values are per step of (seed: 20 or 50 Hz)")
    q_v: float = knob(0.05, lo=0.0, hi=INF, hi_open=True, why="m/s per step: random walk of v without odometry (constant-velocity model)")
    q_w: float = knob(0.05, lo=0.0, hi=INF, hi_open=True, why="rad/s per step: random walk of w without odometry")
    # Odometry noise per unit of motion, as a wheel-odometry model: each increment of length
    # d and turn dh adds G diag(odom_sigma_d^2 |d|, odom_sigma_h_per_m^2 |d| +
    # odom_sigma_h_per_rad^2 |dh|) G^T plus odom_sigma_lateral^2 |d| across the track, so the
    # uncertainty follows the motion whatever the odometry rate. 0 = only the time-based Q.
    # An odometry event that states its own covariance is used as stated instead.
    odom_sigma_d: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="m per sqrt(m) driven, along track")
    odom_sigma_lateral: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="m per sqrt(m) driven, side slip")
    odom_sigma_h_per_m: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="rad per sqrt(m) driven")
    odom_sigma_h_per_rad: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="rad per sqrt(rad) turned")
    range_sigma: float = knob(0.1, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="m; R = range_sigma^2 (seed R 0.0025-0.0225) unless a range states its own sigma")
    # R re-estimated from the robust spread of the innovations (MAD minus the predicted part
    # H P H^T): the filter then runs on a ranger of unknown noise.
    range_sigma_adaptive: bool = knob(True, why="a fixed R that is wrong for the ranger is the seed's core mis-tuning")
    range_sigma_window: int = knob(200, lo=10, hi=100000, why="innovations in the adaptive estimate")
    range_sigma_min: float = knob(0.03, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="m: floor of the adaptive estimate, never an over-sure R")
    range_sigma_max: float = knob(5.0, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="m: ceiling of the adaptive estimate")
    odometry_factor_adaptive: bool = knob(True, why="the odometry's noise (model or statement) is a prior: a variance "
                                          "factor on it is learnt from the ranges' innovations, weighted by the "
                                          "odometry's share of each one (rosam.core.noise_scale)")
    odometry_factor_min: float = knob(1e-3, lo=1e-9, hi=1.0, why="the factor's floor (variance): odometry at most ~30x better than its model")
    odometry_factor_max: float = knob(1.0, lo=1.0, hi=1e9, why="the factor's ceiling (variance): 1, only a pessimistic model is corrected, since NIS above the median also comes from the EKF's own over-confidence (linearisation, anchors), which more odometry noise would not mend (plaza2: factor 5.3, online 0.71 -> 1.24 m)")
    odometry_factor_prior: float = knob(3.0, lo=0.0, hi=1e9, why="the factor's prior weight, in fully informative ranges: a "
                                        "few, so a survey's one range per beacon moves it (sim:survey: 50 ranges in 1900 s)")
    stated_factor_max: float = knob(100.0, lo=1.0, hi=1e6, why="a stated sigma is a prior: with range_sigma_adaptive its "
                                    "ranges' normalised innovations give the factor between their real noise and the "
                                    "statement, kept within [1 / this, this]")


@dataclass
class GateConfig:
    """Outliers: the Mahalanobis gate, the reset after repeated rejections, the median."""

    # NIS = y^2 / S against a chi-square with 1 dof: 3.84 is its 95 % point, 5.99 the seed's
    # table value (95 % for 2 dof), 5-7 the seed's soft gate in multipath.
    nis_max: float = knob(5.99, lo=0.0, hi=INF, hi_open=True, why="rejects ranges whose innovation is too large for S; 0 = off")
    resets_after: int = knob(3, lo=0, hi=1000, why="consecutive rejections of one anchor that reset its block (the filter had grown over-sure); 0 = never")
    median_window: int = knob(1, lo=1, hi=1000, why="per-anchor median of the last N ranges against multipath jitter (seed: 5); 1 = off, as its lag costs more than the gate leaves")
    median_max_age_s: float = knob(2.0, lo=0.0, lo_open=True, hi=INF, why="older ranges leave the median window")


@dataclass
class AnchorsConfig:
    """How anchors enter the state: known, surveyed or unknown; re-survey of a wrong one."""

    # Known anchors come from the source's metadata (with their sigma) and from `known` here:
    # id -> [x, y] or [x, y, sigma]; sigma 0 locks the anchor.
    known: dict[str, list[float]] = knob({}, why="tape-measured anchors (seed way 1)")
    known_sigma: float = knob(0.3, lo=0.0, hi=INF, hi_open=True, why="m, for a `known` entry without a sigma (seed: (0.3 m)^2 rough, (0.1 m)^2 tape)")
    init: str = knob("survey", choices=("survey", "unknown"),
                     why="survey: join once a robust multilateration is well conditioned and unambiguous (seed way 2); "
                         "unknown: join at once at a guess with covariance unknown_cov (seed way 3)")
    unknown_cov: float = knob(100.0, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="m^2, initial covariance of an unknown anchor (seed: up to 100)")
    guesses: dict[str, list[float]] = knob({}, why="id -> [x, y] start of an unknown anchor; else robot + range to its left")
    # A surveyed anchor that needs resurvey_after_resets gate resets within resurvey_window_s,
    # each after rejections that agree (one state error, not NLOS), sits in the wrong basin
    # (mirror image, outlier-dragged fit): the seed's reset keeps it there, so it leaves the
    # state and is surveyed again.
    resurvey_after_resets: int = knob(3, lo=0, hi=1000, why="gate resets that send a surveyed anchor back to the survey; 0 = never")
    resurvey_window_s: float = knob(10.0, lo=0.0, lo_open=True, hi=INF, why="s within which those resets must fall")


@dataclass
class SurveyConfig:
    """Delayed initialisation: multilateration from dead-reckoned positions and ranges."""

    min_ranges: int = knob(20, lo=4, hi=100000, why="ranges before a fit is tried")
    max_ranges: int = knob(400, lo=4, hi=100000, why="newest ranges kept per anchor")
    min_baseline_sigmas: float = knob(4.0, lo=0.0, hi=INF, why="the path's extent along its main axis, in the ranges' sigma (below), before a fit joins: a fit over a short arc joined metres off")
    range_sigma: float = knob(0.5, lo=0.0, lo_open=True, hi=INF, hi_open=True, why="m: the unit of the survey's tests for ranges that state no sigma (at 0.5 m the metres chosen on Plaza: 2 m, 0.5 m); a statement times the data's factor replaces it, or the fit's spread when larger. Not the fit's spread alone: before calibration that is mostly the ranger's scale and offset (the 7 %, +0.5 m ranger's anchors went 1.4 -> 3.2 m off)")
    every: int = knob(5, lo=1, hi=100000, why="refit after this many new ranges (cost)")
    max_sigma_sigmas: float = knob(1.0, lo=0.0, lo_open=True, hi=INF, why="largest fit std accepted, in the ranges' sigma (its geometry's dilution of precision: well conditioned)")
    ambiguity: float = knob(25.0, lo=0.0, hi=INF, why="cost gap (chi-square units) the runner-up minimum must lose by: waits out the mirror image")
    cov_inflation: float = knob(4.0, lo=1.0, hi=INF, hi_open=True, why="the fit takes the positions as exact: its covariance is inflated for their drift")
    grid: int = knob(60, lo=8, hi=1000, why="cells per side of the coarse search grid")
    # The mirror image across a straight path is told apart only by how the path bends; a
    # bend within the robot's own position uncertainty may be drift.
    bend_sigmas: float = knob(0.15, lo=0.0, hi=INF, why="join once the path's bend (std across its main axis) exceeds this many robot position sigmas; 0 = off")
    # The fit takes the dead-reckoned positions as exact, so its residuals are the ranges'
    # noise plus the odometry's drift over the buffer. When the ranges state their sigma, a
    # robust residual scale far from it says the statement is wrong: the anchor joins all the
    # same, and the statement is weighed by the data's factor (noise.stated_factor_max). The
    # allowance is this many standard errors of the scale estimate (1.17 sigma / sqrt(n)).
    stated_sigma_z: float = knob(4.0, lo=0.0, hi=INF, why="standard errors off the stated range sigma a fit's residual scale may be before the statement is reported wrong and the fit's spread replaces it; 0 = never")


@dataclass
class ConsistencyConfig:
    """Per-anchor innovation monitor: NIS medians against the chi-square's; an anchor whose
    ranges persistently disagree with the state is suspended (the EKF leans on odometry)."""

    enabled: bool = knob(True, why="off: every range is weighted by its (stated or adaptive) R only")
    window: int = knob(30, lo=5, hi=100000, why="ranges per anchor in one consistency window")
    # Under consistency a window's NIS median exceeds 3 x 0.455 with probability ~0.3 % (30 ranges);
    # two windows in a row, ~1e-5.
    median_ratio_max: float = knob(3.0, lo=1.0, hi=INF, why="NIS median / chi-square median above which a window fails")
    # With R estimated online (no stated sigma) the adaptive R already follows the innovations'
    # spread, and the windows that still fail come from the range calibration drifting along
    # the scale / map-size direction (sim:bias, sim:loop with a 7 % scale): suspending those
    # anchors there took sim:loop's ATE from 1.19 to 0.91 m but its anchor RMSE from 1.42 to
    # 1.68 m. So by default only a stated sigma is held to account; failures are reported either way.
    suspend_adaptive: bool = knob(False, why="also suspend anchors whose R is estimated online (no stated sigma)")
    persist_windows: int = knob(2, lo=1, hi=1000, why="failed windows in a row that suspend an anchor: a start-up transient (an anchor just joined) fails one")


@dataclass
class CalibrationConfig:
    """Range calibration in the state: z = scale * d + offset (antenna delay, clock error)."""

    mode: str = knob("global", choices=("global", "per_anchor", "off"), why="one (scale, offset) for all anchors, one per anchor, or none")
    scale_sigma0: float = knob(0.1, lo=0.0, hi=INF, hi_open=True, why="prior sigma of the scale around 1")
    offset_sigma0: float = knob(0.5, lo=0.0, hi=INF, hi_open=True, why="m, prior sigma of the offset around 0")
    q: float = knob(1e-9, lo=0.0, hi=INF, hi_open=True, why="variance per step on scale and offset: they barely drift")
    # Ranges alone cannot tell a range scale from the map's size (z = s d is unchanged when the
    # map grows by k and s shrinks by k): hold s at 1 until odometry gives the metric.
    scale_needs_odometry: bool = knob(True, why="without a metric motion reference the scale drifts with the map's size")


@dataclass
class StartConfig:
    """The start: its uncertainty, and the hold when no start pose is given."""

    sigma_xy: float = knob(0.01, lo=0.0, hi=INF, hi_open=True, why="m: the start pose is the frame")
    sigma_theta: float = knob(0.01, lo=0.0, hi=INF, hi_open=True, why="rad")
    sigma_v: float = knob(1.0, lo=0.0, hi=INF, hi_open=True, why="m/s, matters only without odometry")
    sigma_w: float = knob(0.5, lo=0.0, hi=INF, hi_open=True, why="rad/s, matters only without odometry")
    # No start pose (live) but >= 3 known anchors: hold until the ranges fix the position, then
    # until the fixes have moved heading_baseline_m (heading from motion), then replay.
    window_s: float = knob(0.5, lo=0.0, lo_open=True, hi=INF, why="s of ranges the start fix uses")
    heading_baseline_m: float = knob(1.5, lo=0.0, lo_open=True, hi=INF, why="m the fixes must move before their direction gives the heading: "
                                                                              "a filter started far off in heading does not come back by linearised updates")
    hold_max_s: float = knob(30.0, lo=0.0, hi=INF, why="s to wait for motion; then start at the fix with an unknown heading")
    check_sigmas: float = knob(5.0, lo=0.0, lo_open=True, hi=INF, why="a stated start pose among 3+ known anchors is checked "
                               "against the start the hold would find; beyond this many sigmas it contradicts them: the "
                               "filter restarts from the anchors' start")
    # Several robots in one state (joint.JointEKF): a robot with no stated start and fewer than 3
    # known anchors is placed from its ranges to the anchors already in the state (rosam.core.placement).
    place_heading_sigma: float = knob(0.1, lo=0.0, lo_open=True, hi=INF, hi_open=True, why=(
        "several robots: a robot with no stated start joins the state once its ranges to the mapped anchors fix its "
        "heading this well (rad; an angle, so one value for a room and a kilometre field; the smoother's "
        "rosam.startup.place_heading_sigma)"))
    place_span_s: float = knob(10.0, lo=0.0, lo_open=True, hi=INF, hi_open=True, why=(
        "several robots: s of a waiting robot's ranges and dead-reckoned path its heading is fitted on (the "
        "smoother: its window's lag)"))


@dataclass
class GaugeConfig:
    """What pins the map's frame besides the start pose (seed failures 1 and 3)."""

    reference_anchor: str = knob("", why="lock this anchor (covariance 0) when it joins: pins the map; empty = none")
    heading_sigma: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="rad: weak heading observation from integrated odometry heading against a rotated map; 0 = off")


@dataclass
class NumericsConfig:
    """Numerical safety (seed failure 2)."""

    distance_floor: float = knob(1e-6, lo=0.0, lo_open=True, hi=1.0, why="m: keeps the range Jacobian finite at d = 0")
    # Joseph form keeps P symmetric and definite up to round-off; the O(n^3) eigenvalue check
    # is the backstop for what round-off and resets leave, so it runs on a cadence.
    psd_check_every: int = knob(10, lo=0, hi=10 ** 9, why="updates between positive-definiteness checks (0 = off): a Cholesky, O(n^3), the eigenvalues only when it fails")
    min_eigenvalue: float = knob(0.0, lo=0.0, hi=INF, hi_open=True, why="below this the anchor block carrying the offending direction resets")


@dataclass
class EKFConfig:
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    anchors: AnchorsConfig = field(default_factory=AnchorsConfig)
    survey: SurveyConfig = field(default_factory=SurveyConfig)
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    start: StartConfig = field(default_factory=StartConfig)
    gauge: GaugeConfig = field(default_factory=GaugeConfig)
    numerics: NumericsConfig = field(default_factory=NumericsConfig)
