"""Evaluation like evo's: RPE, alignment choices, the time offset, pose and anchor NEES, --gt."""
import json
import math

import numpy as np
import pytest

from cli_helpers import metrics, one_line_error, run_quiet
from rosam.alignment import align, time_offset
from rosam.config import load_config
from rosam.consistency import anchor_nees, pose_nees
from rosam.core.errors import ConfigError
from rosam.core.estimator import AnchorEstimate
from rosam.core.source import EstimatorContext, GroundTruth
from rosam.core.trajectory import Trajectory
from rosam.core.tum import write_tum
from rosam.estimators import make_estimator
from rosam.metrics import Rigid2D, ate
from rosam.rpe import rpe
from rosam.runner import run_estimators
from rosam.sources import open_source


def _loop(n=400):
    t = np.linspace(0.0, 200.0, n)
    poses = np.column_stack([20 * np.cos(t / 30), 12 * np.sin(t / 30), t / 30 + math.pi / 2])
    return Trajectory(t, poses)


def _moved(traj, angle=0.6, shift=(4.0, -3.0), scale=1.0):
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    xy = scale * traj.xy @ R.T + np.asarray(shift)
    return Trajectory(traj.t, np.column_stack([xy, traj.poses[:, 2] + angle]))


# --- RPE ----------------------------------------------------------------------------------------

def _se2(p):
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


def _hand_rpe(t, est, ref, delta, unit):
    """RPE written out by hand: homogeneous matrices, a loop, no rosam code."""
    trans, rot = [], []
    dist = [0.0]
    for k in range(1, len(ref)):
        dist.append(dist[-1] + math.hypot(ref[k][0] - ref[k - 1][0], ref[k][1] - ref[k - 1][1]))
    along = dist if unit == "m" else list(t)
    for i in range(len(ref)):
        j = next((j for j in range(i, len(ref)) if along[j] >= along[i] + delta), None)
        if j is None:
            continue
        d_ref = np.linalg.inv(_se2(ref[i])) @ _se2(ref[j])
        d_est = np.linalg.inv(_se2(est[i])) @ _se2(est[j])
        E = np.linalg.inv(d_ref) @ d_est
        trans.append(math.hypot(E[0, 2], E[1, 2]))
        rot.append(abs(math.degrees(math.atan2(E[1, 0], E[0, 0]))))
    return len(trans), math.sqrt(np.mean(np.square(trans))), math.sqrt(np.mean(np.square(rot)))


@pytest.fixture(scope="module")
def plaza2_dead_reckoning():
    """Plaza2's wheel odometry, dead-reckoned: a real trajectory with real drift (no gtsam)."""
    cfg = load_config()
    src = open_source("plaza2", cfg)
    est = make_estimator("deadreckoning", cfg, EstimatorContext.from_meta(src.meta))
    res = run_estimators(src, {"dr": est})
    return res.runs["dr"].final, src.meta.ground_truth


@pytest.mark.parametrize("delta,unit", [(10.0, "m"), (25.0, "m"), (10.0, "s")])
def test_rpe_on_plaza_matches_a_hand_computation(plaza2_dead_reckoning, delta, unit):
    traj, gt = plaza2_dead_reckoning
    keep = gt.scored(traj.t)
    t, est = traj.t[keep], traj.poses[keep]
    ref = gt.trajectory.poses_at(t)
    step = 7  # every 7th pose: the hand loop is quadratic-ish, the check is the same
    sub = Trajectory(t[::step], est[::step])
    pairs, trans, rot = _hand_rpe(t[::step].tolist(), est[::step].tolist(), ref[::step].tolist(), delta, unit)
    got = rpe(sub, gt, delta, unit)
    assert got["pairs"] == pairs > 50
    assert got["trans_rmse_m"] == pytest.approx(trans, rel=1e-9)
    assert got["rot_rmse_deg"] == pytest.approx(rot, rel=1e-9)
    assert got["trans_rmse_m"] > 0.05  # dead reckoning drifts: the test could fail


def test_rpe_ignores_the_frame_and_sees_a_scale_error():
    gt = GroundTruth(_loop())
    assert rpe(_moved(gt.trajectory), gt, 5.0)["trans_rmse_m"] < 1e-9
    scaled = rpe(_moved(gt.trajectory, scale=1.1), gt, 5.0)
    # every stretch of about 5 m is 10 % long: about 0.5 m off, never zero
    assert 0.45 < scaled["trans_rmse_m"] < 0.6
    assert scaled["rot_rmse_deg"] < 1e-6


def test_rpe_with_no_pair_says_so():
    gt = GroundTruth(_loop(20))
    r = rpe(gt.trajectory, gt, 1e6)
    assert r["pairs"] == 0 and r["trans_rmse_m"] is None


# --- alignment ----------------------------------------------------------------------------------

def test_sim2_recovers_a_scale_that_se2_cannot():
    gt = GroundTruth(_loop())
    est = _moved(gt.trajectory, scale=0.8)
    se2, _ = ate(est, gt, align="se2")
    sim2, T = ate(est, gt, align="sim2")
    assert sim2 < 1e-9 < se2
    assert T.s == pytest.approx(1 / 0.8) and T.method == "sim2"


def test_origin_puts_the_first_pose_on_the_truths():
    gt = GroundTruth(_loop())
    est = _moved(gt.trajectory, angle=-1.2, shift=(10.0, 5.0))
    value, T = ate(est, gt, align="origin")
    assert value < 1e-9
    assert T.angle == pytest.approx(1.2)
    # a heading error at the start swings the whole path: origin shows it, se2 fits it away
    bent = Trajectory(est.t, est.poses.copy())
    bent.poses[:, :2] = _moved(Trajectory(est.t, est.poses), angle=0.05, shift=(0, 0)).xy
    assert ate(bent, gt, align="origin")[0] > 0.5 > ate(bent, gt, align="se2")[0]


def test_first_n_scores_the_drift_after_them():
    gt = GroundTruth(_loop())
    drift = gt.trajectory.poses.copy()
    drift[200:, 0] += np.linspace(0, 5, 200)  # the second half walks off
    est = Trajectory(gt.trajectory.t, drift)
    first, T = ate(est, gt, align="first_n", n=100)
    assert T.method == "first_n" and abs(T.angle) < 1e-9  # the first 100 poses are exact
    assert first > ate(est, gt, align="se2")[0]
    assert ate(est, gt, align="none")[0] == pytest.approx(first)


def test_unknown_alignment_is_a_config_error():
    with pytest.raises(ValueError):
        align(np.zeros((3, 3)), np.zeros((3, 3)), "se3")
    from rosam.config import Config, merge
    with pytest.raises(ConfigError, match="evaluation.align"):
        merge(Config(), {"evaluation": {"align": "se3"}})


# --- time offset --------------------------------------------------------------------------------

@pytest.mark.parametrize("offset", [0.0, 0.37, -1.1])
def test_time_offset_is_found(offset):
    gt = GroundTruth(_loop(2000))
    # the estimate at time t is where the truth was at t + offset
    t = np.linspace(5.0, 195.0, 600)
    est = gt.trajectory.positions_at(t + offset)
    dt, rest = time_offset(t, est, gt, 2.0, 0.05)
    assert dt == pytest.approx(offset, abs=0.01)
    assert rest < 0.02


# --- NEES ---------------------------------------------------------------------------------------

def test_pose_nees_of_errors_drawn_from_the_stated_covariance_is_its_dof(rng):
    gt = GroundTruth(_loop(3000))
    P = np.diag([0.04, 0.09, 0.01])
    e = rng.multivariate_normal(np.zeros(3), P, size=3000)
    est = Trajectory(gt.trajectory.t, gt.trajectory.poses + e)
    covs = np.repeat(P[None], 3000, axis=0)
    honest = pose_nees(est, covs, gt, Rigid2D.identity())
    assert honest["mean"] == pytest.approx(3.0, rel=0.08) and honest["count"] == 3000
    assert honest["position"]["mean"] == pytest.approx(2.0, rel=0.08)
    # ellipses 3x too small in sigma: NEES 9x
    assert pose_nees(est, covs / 9, gt, Rigid2D.identity())["mean"] == pytest.approx(27.0, rel=0.1)
    covs[:10] = np.nan  # poses given without a covariance are not scored
    assert pose_nees(est, covs, gt, Rigid2D.identity())["count"] == 2990


def test_pose_nees_rotates_the_error_and_covariance_with_the_alignment(rng):
    gt = GroundTruth(_loop(2000))
    P = np.array([[0.09, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.0025]])  # long in x
    e = rng.multivariate_normal(np.zeros(3), P, size=2000)
    est = Trajectory(gt.trajectory.t, gt.trajectory.poses + e)
    moved = _moved(est, angle=1.0, shift=(3, 3))
    c, s = math.cos(1.0), math.sin(1.0)
    G = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    covs = np.repeat((G @ P @ G.T)[None], 2000, axis=0)  # the moved frame's covariance
    _, T = ate(moved, gt)
    assert pose_nees(moved, covs, gt, T)["mean"] == pytest.approx(3.0, rel=0.1)


def test_anchor_nees_by_hand():
    gt = GroundTruth(_loop(), anchors={"a": (1.0, 2.0), "b": (0.0, 0.0)})
    anchors = {"a": AnchorEstimate(np.array([1.3, 2.0]), np.diag([0.09, 0.04])),
               "b": AnchorEstimate(np.array([0.0, -0.4]), np.diag([0.01, 0.04])),
               "c": AnchorEstimate(np.array([5.0, 5.0]), np.eye(2))}  # no truth: not scored
    out = anchor_nees(anchors, gt, Rigid2D.identity())
    assert out["per_anchor"] == pytest.approx({"a": 0.3 ** 2 / 0.09, "b": 0.4 ** 2 / 0.04})
    assert out["count"] == 2 and out["mean"] == pytest.approx((1.0 + 4.0) / 2)


# --- through the command line -------------------------------------------------------------------

def test_metrics_json_and_report_carry_every_new_figure(capsys, tmp_path):
    rc, _, err = run_quiet(capsys, "compare", "sim:default?duration_s=60&seed=1", "-e", "ekf,deadreckoning",
                           "--out", tmp_path / "o", "--no-rrd")
    assert rc == 0, err
    m = metrics(tmp_path / "o")["estimators"]["ekf"]
    for key in ("rpe_distance", "rpe_time", "alignment", "time_offset_s", "pose_nees", "anchor_nees"):
        assert m[key] is not None, key
    assert m["alignment"]["method"] == "se2"
    assert m["rpe_distance"]["pairs"] > 0 and m["pose_nees"]["count"] > 0
    assert abs(m["time_offset_s"]) < 0.2  # a sim's clocks agree
    md = (tmp_path / "o" / "report.md").read_text()
    assert "RPE per distance, translation RMSE (m)" in md and "pose NEES" in md and "anchor NEES" in md


def test_gt_file_for_any_source_and_align_option(capsys, tmp_path):
    spec = "sim:default?duration_s=60&seed=2"
    src = open_source(spec, load_config())
    write_tum(tmp_path / "truth.tum", src.meta.ground_truth.trajectory)
    with open(tmp_path / "truth.tum", "a") as f:
        f.write("# a comment is fine\nnot a pose line\n1 2 3\n")
    rc, _, err = run_quiet(capsys, "run", spec, "-e", "ekf", "--out", tmp_path / "own")
    assert rc == 0, err
    rc, _, err = run_quiet(capsys, "run", spec, "-e", "ekf", "--out", tmp_path / "file", "--gt",
                           tmp_path / "truth.tum", "--align", "sim2")
    assert rc == 0, err
    assert "2 unreadable line(s) skipped" in err
    own, given = metrics(tmp_path / "own")["estimators"]["ekf"], metrics(tmp_path / "file")["estimators"]["ekf"]
    assert given["alignment"]["method"] == "sim2"
    # the file's truth is the sim's (to TUM's 1e-6 m): the figures agree, a Sim(2) fit can only lower ATE
    assert given["ate_final_m"] <= own["ate_final_m"] + 1e-6
    assert given["rpe_distance"]["trans_rmse_m"] == pytest.approx(own["rpe_distance"]["trans_rmse_m"], abs=1e-4)
    assert json.loads((tmp_path / "file" / "config.json").read_text())["evaluation"]["align"] == "sim2"


def test_gt_file_errors_are_one_line(capsys, tmp_path):
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=5", "-e", "deadreckoning", "--out", tmp_path / "o",
                           "--gt", tmp_path / "missing.tum")
    one_line_error(rc, err, "ground truth file not found")
    (tmp_path / "junk.tum").write_text("hello\nworld\n")
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=5", "-e", "deadreckoning", "--out", tmp_path / "o",
                           "--gt", tmp_path / "junk.tum")
    one_line_error(rc, err, "no TUM pose line", "2 line(s) unreadable")
    rc, _, err = run_quiet(capsys, "run", "sim:default?duration_s=5", "-e", "deadreckoning", "--out", tmp_path / "o",
                           "--align", "se3")
    one_line_error(rc, err, "evaluation.align")
