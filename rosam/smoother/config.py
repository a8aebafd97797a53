"""Settings of the sliding-window iSAM2 smoother. Importing this does not import gtsam."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SmootherConfig:
    # Window: poses older than lag_s are marginalised (inf or <= 0 keeps every pose: full iSAM2).
    lag_s: float = 10.0
    # Keyframes: a pose variable every keyframe_s of data (or keyframe_m driven, whichever
    # first); the odometry between is composed into one factor with its noise grown.
    keyframe_s: float = 0.5
    keyframe_m: float = 2.0
    # Range measurement model: z = scale * distance + offset + noise.
    range_sigma: float = 0.5
    robust_kernel: str = "huber"  # huber | tukey | cauchy | none
    robust_k: float = 1.345  # kernel width in sigmas
    gate_sigma: float = 4.0  # innovation gate |y| / sqrt(S) before a range factor is added
    gate_after_s: float = 5.0  # gate only once the anchor has been in the graph this long
    # Odometry noise (variance grows with the motion: a random walk per metre and per radian).
    odom_sigma_xy_per_sqrt_m: float = 0.02
    odom_sigma_theta_per_sqrt_m: float = 0.01
    odom_sigma_theta_per_sqrt_rad: float = 0.05
    odom_sigma_floor: float = 1e-3
    # Without odometry: a random-walk motion prior between poses (m / sqrt(s)).
    random_walk_sigma: float = 1.0
    no_odometry_after_s: float = 2.0
    # Without a start pose but with 3+ known anchors: the start position from the first
    # ranges (StartFinder over start_window_s, its uncertainty floored at start_range_sigma),
    # an uninformative heading prior, the heading found once start_heading_after_m driven.
    start_window_s: float = 2.0
    start_range_sigma: float = 0.1
    start_max_wait_s: float = 30.0
    start_heading_sigma: float = 3.14159
    start_heading_after_m: float = 1.5
    # Gauge: the first pose is the frame.
    first_pose_sigma_xy: float = 0.01
    first_pose_sigma_theta: float = 0.01
    # Range self-calibration (weak priors at scale 1 and offset 0).
    calibrate: bool = True
    per_anchor_calibration: bool = False
    scale_prior_sigma: float = 0.2
    offset_prior_sigma: float = 1.0
    # Hold the calibration at its prior mean (sigma calib_hold_sigma) while the driven path is
    # nearly straight (path straightness sqrt(lambda_min / lambda_max) of the keyframe
    # positions below calib_free_straightness): along a line, scale and offset trade off
    # against the anchors' distances (far anchors see almost the same range curve for a
    # scaled map), and the weak priors let the window drift into a wrong basin. Released
    # (the hold factor removed) once the path has bent. 0 disables the hold. Measured
    # start-up straightness: sweep F1 (80 m field, straight edge) 0.04 (held: online ATE
    # 62 m -> 0.14 m); sim:bias 0.14 and sim:loop 0.12, whose calibration the start-up
    # batch does fix (holding it there cost sim:bias 0.03 -> 0.085 m online), Plaza more.
    calib_free_straightness: float = 0.1
    calib_hold_sigma: float = 1e-3
    # The start-up batch is also started from anchors multilaterated on ranges corrected by
    # these range offsets (in offset_prior_sigma units); the lowest robust cost wins (the
    # initialiser's uncorrected fit can lead to a neighbouring basin: sweep F2).
    startup_offset_starts: tuple = (-1.0, 1.0)
    # Anchor initialisation from data (robust multilateration over dead-reckoned poses).
    init_min_ranges: int = 12
    init_min_anchors: int = 3  # start the incremental phase once this many are initialised
    init_max_wait_s: float = 60.0  # ... or after this long with at least one
    anchor_init_sigma_floor: float = 0.5
    # Re-check of an initialised anchor: when at least recheck_reject_fraction of its last
    # recheck_window ranges were gated out, a fresh multilateration over the smoothed path
    # (its latest recheck_evidence ranges) is compared with it; it moves there only when most
    # of those ranges miss it (NLOS outliers never make most miss), the fresh fit is well
    # fixed, and beats it by the likelihood-ratio margin recheck_chi2.
    anchor_recheck: bool = True
    recheck_window: int = 20
    recheck_evidence: int = 150  # the anchor's latest ranges the fresh fit is made on
    recheck_reject_fraction: float = 0.5
    recheck_chi2: float = 12.0
    # iSAM2
    relinearize_threshold: float = 0.05
    # Relinearisation checked at every update. Every 10th is ~10-30 % cheaper and gives a
    # slightly better trajectory on Plaza (online/final 0.365/0.277 m vs 0.384/0.295), but
    # worse online anchors (Plaza1 worst 0.82 m vs 0.46 m before refine; sim:nlos seed 7
    # 0.18 vs 0.08 m): the map matters live, where there is no refine.
    relinearize_skip: int = 1
    # The online estimate's covariance: the latest keyframe's marginal, recomputed every
    # cov_every updates and grown by the odometry since in between (keeps estimate() cheap).
    cov_every: int = 10
    # Final refinement (batch Levenberg-Marquardt over the whole log). keep_history: keep
    # every factor's record for it (only ever for a finite source; a live one keeps none, and
    # off, memory stays flat on any log).
    keep_history: bool = True
    # "alternating": native range factors on ranges corrected by the current calibration,
    # alternated with a closed-form calibration update (the same cost, ~Nx faster);
    # "custom": one joint solve with the calibrated Python CustomFactor.
    refine_method: str = "alternating"
    refine_max_outer: int = 12
    refine_max_iterations: int = 100
    # Wall-time budget of refine() (seconds; <= 0: none). At the limit it stops and keeps the
    # best estimate so far; and a batch whose robust cost is not below the smoother's own is
    # never adopted (a bad start can lead LM into a worse basin of the same cost).
    refine_max_s: float = 30.0
