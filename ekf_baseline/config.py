"""Settings of the reference EKF (the ``[ekf]`` section; no numpy needed to read them).

Every row of the seed's parameter table is here (q_xy, q_theta, R via range_sigma, the
anchor initial covariance, the Mahalanobis gate), with the seed's values or better ones
measured on the sim and the Plaza logs; /work/helpers/ekf_readme.md says which and why.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class EKFConfig:
    # --- motion model --------------------------------------------------------------
    # Odometry noise, as a real filter models it: variances per unit of motion, so the
    # uncertainty grows with the distance driven and the angle turned, whatever the odometry
    # rate. Each increment (d, dh) adds G diag(var_d, var_h) G^T (G = d pose / d (d, dh))
    # plus a lateral (slip) variance, with
    #   var_d = odom_sigma_d^2 |d|,  var_h = odom_sigma_h_per_m^2 |d| + odom_sigma_h_per_rad^2 |dh|.
    # `rosam calibrate odometry` fits these from a recording with a reference path (the sim:
    # 0.015, 0.003, 0.014, 0.011 with q_xy 0.0007, q_theta 0.0014).
    # Default 0 (off): measured on Plaza no setting of them beat the time-based Q below
    # (Plaza2 0.77-1.04 m vs 0.62 m): there the noise is not the wheels' alone.
    odom_sigma_d: float = 0.0  # m per sqrt(m) driven (along track)
    odom_sigma_lateral: float = 0.0  # m per sqrt(m) driven (side slip)
    odom_sigma_h_per_m: float = 0.0  # rad per sqrt(m) driven
    odom_sigma_h_per_rad: float = 0.0  # rad per sqrt(rad) turned
    # Time-based Q (the seed's: q_xy 0.01-0.05, q_theta 0.01-0.1, per prediction step at
    # predict_rate_hz; a step of another length dt adds q^2 * dt * predict_rate_hz): noise
    # that does not come from the wheels (standing still, unmodelled slip, timing).
    q_xy: float = 0.02  # m per step
    q_theta: float = 0.002  # rad per step
    q_other: float = 1e-6  # variance per step on every other dimension (keeps P definite)
    q_calibration: float = 1e-9  # variance per step on range scale/offset (they barely drift)
    predict_rate_hz: float = 20.0
    # Without odometry v and w are a random walk (constant-velocity model).
    q_v: float = 0.05  # m/s per step
    q_w: float = 0.05  # rad/s per step
    start_sigma_xy: float = 0.01  # initial robot position sigma (m): the start pose is the frame
    start_sigma_theta: float = 0.01  # rad
    # No start pose given (live) but >= 3 known anchors: hold the filter until the ranges fix
    # the position (rosam.core.trilateration.StartFinder over start_window_s), then until the
    # fixes have moved start_heading_baseline m, whose direction against the odometry's own
    # gives the heading; the held events are then replayed from the first fix. If the robot
    # does not move within start_hold_max_s it starts at the fix with an unknown heading.
    start_window_s: float = 0.5
    start_heading_baseline: float = 1.5  # m
    start_hold_max_s: float = 30.0
    start_sigma_v: float = 1.0  # m/s, only matters without odometry
    start_sigma_w: float = 0.5  # rad/s

    # --- range measurement (seed table: R_range 0.0025-0.0225) -------------------------
    range_sigma: float = 0.1  # m; R = range_sigma^2 unless a range carries its own sigma
    # Estimate R online from the robust spread of the innovations (MAD, minus the predicted
    # part H P H^T): the filter then runs on a ranger of unknown noise (Plaza: ~0.5 m).
    range_sigma_adaptive: bool = True
    range_sigma_window: int = 200  # innovations in the adaptive estimate
    range_sigma_min: float = 0.03  # bounds of the adaptive estimate (m)
    range_sigma_max: float = 5.0
    distance_floor: float = 1e-6  # m; keeps the Jacobian finite at d = 0 (seed failure 2)

    # --- outlier handling (seed table: gate 5.99) --------------------------------------
    # Gate on the normalised innovation squared NIS = y^2 / S (chi-square, 1 dof): 3.84 is
    # the 95 % point for 1 dof, 5.99 the seed's table value (95 % for 2 dof), 5-7 the
    # seed's "soft" gate in multipath. 0 switches the gate off.
    gate: float = 5.99
    gate_resets_after: int = 3  # consecutive rejections of one anchor -> reset its block
    # Per-anchor median over the last N ranges (1 = off). Off by default: measured, the lag
    # of a 5-sample median on a moving robot costs more than the gate leaves (readme).
    median_window: int = 1
    median_max_age_s: float = 2.0  # older ranges leave the median window

    # --- anchors: three initialisation paths (seed) ------------------------------------
    # Known anchors come from the source's metadata (with their sigma) and from `anchors`
    # here: id -> [x, y] or [x, y, sigma]. Others are initialised by `anchor_init`:
    #  "survey": least-squares multilateration from dead-reckoned poses and ranges, joining
    #            the state only when well conditioned and unambiguous (delayed init);
    #  "unknown": joins at once at a guess (anchor_guesses, else robot + range to the left)
    #            with covariance anchor_unknown_cov (seed: up to 100).
    anchors: dict[str, list[float]] = field(default_factory=dict)
    known_anchor_sigma: float = 0.3  # m, for an `anchors` entry without a sigma (seed: 0.3)
    anchor_init: str = "survey"
    anchor_unknown_cov: float = 100.0  # m^2
    anchor_guesses: dict[str, list[float]] = field(default_factory=dict)
    survey_min_ranges: int = 20
    survey_max_ranges: int = 400  # newest kept per anchor
    # m the robot must have moved before a fit is tried: 1 m let a fit over a short arc in
    # (sim seed 3: anchor 1.8 m off with sigma 0.7, map wrecked); 2 m changes nothing on Plaza.
    survey_min_baseline: float = 2.0
    survey_every: int = 5  # refit after this many new ranges to an anchor
    survey_max_sigma: float = 0.5  # m: largest fit std accepted (well conditioned)
    survey_ambiguity: float = 25.0  # cost gap (chi2 units) the runner-up minimum must lose by
    survey_cov_inflation: float = 4.0  # the fit ignores pose drift; inflate its covariance
    survey_grid: int = 60  # cells per side of the coarse search grid
    # Join only once the path's bend (std of the survey positions across its main axis)
    # exceeds survey_bend_sigmas x the robot's position sigma: the fit's cost gap takes the
    # positions as exact, so a bend within the drift does not resolve the mirror image (sim
    # 80 m field, straight first leg: two anchors mirrored, ATE 69 m -> 0.18 m). 1.0 never
    # joined there (the sigma grows without anchors) and cost Plaza1 0.47 -> 0.83 m; 0.5 also
    # never joined; 0.25 and 0.15 leave Plaza unchanged, 0.15 is better on the base sims
    # (loop 0.077 -> 0.044 m) and on the 80 m field (0.095 vs 0.18 m).
    survey_needs_bend: bool = True
    survey_bend_sigmas: float = 0.15
    # A surveyed anchor that needs this many gate resets within resurvey_window_s is in the
    # wrong basin (mirror image, outlier-dragged fit): it leaves the state and is surveyed
    # again from new ranges. 0 = never (the seed's reset only).
    resurvey_after_resets: int = 3
    resurvey_window_s: float = 10.0

    # --- range calibration: z = scale * d + offset (antenna delay, clock error) --------
    range_calibration: str = "global"  # global | per_anchor | off
    scale_sigma0: float = 0.1  # prior sigma around 1
    offset_sigma0: float = 0.5  # m, prior sigma around 0
    # Hold the scale at 1 (offset still learnt) until an odometry event arrives. Without a
    # metric motion reference the scale is not observable from ranges (it trades exactly
    # against the map's size); measured on sim:noodom the EKF then drifts to s = 0.92 with
    # the map 9 % too large, though its anchors are surveyed to 0.1 m (readme).
    scale_needs_odometry: bool = True
    # A surveyed anchor was fitted with the current (scale, offset): join it with that
    # correlation, J = d xy / d(s, b) from the fit's implicit derivative. Correct, but
    # measured mixed, so off: a large range bias is then learnt (loop, s 1.07 b 0.5: ATE
    # 1.25 -> 0.19 m, s 0.956 -> 1.053; Plaza1 anchors 1.07 -> 0.17 m RMSE) while unbiased
    # runs get worse (sim:loop 0.044 -> 0.24 m, Plaza2 0.62 -> 0.86 m, sim:bias 0.40 ->
    # 0.76 m): coupling the map to s lets the linearisation's spurious information on the
    # map-size/scale direction move the whole map (readme, "Range scale drift").
    survey_calibration_cross: bool = False

    # --- gauge (seed failure cases 1 and 3) --------------------------------------------
    # Default: the start pose (from the source, small covariance) is the gauge; the first
    # anchors are surveyed in its frame. Options: lock one anchor once it is in the state
    # (covariance 0), and/or a weak heading observation from integrated odometry heading.
    reference_anchor: str = ""
    heading_sigma: float = 0.0  # rad; 0 = off

    # --- numerical safety (seed failure case 2) ----------------------------------------
    psd_check_every: int = 1  # full smallest-eigenvalue check every N updates (0 = off)
    min_eigenvalue: float = 0.0  # below this (after symmetrising) the offending block resets
