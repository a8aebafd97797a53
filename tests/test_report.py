"""The report's pieces on a hand-made run: alignment of paths, anchors and covariances,
the PNG, the rerun recording and the markdown table."""
from __future__ import annotations

import math
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rosam.core.estimator import AnchorEstimate, Estimate, EstimatorStats
from rosam.core.events import RangeEvent
from rosam.core.source import GroundTruth, Source, SourceMeta
from rosam.core.trajectory import Trajectory, TrajectoryRecorder
from rosam.metrics import Rigid2D, run_metrics
from rosam.report import add_stream_hash
from rosam.report.geometry import ellipse_points, estimator_views, rotate_cov
from rosam.report.markdown import METRIC_ROWS, metrics_rows, report_markdown, versions
from rosam.runner import EstimatorRun, RunResult

ANGLE = math.radians(30.0)
SHIFT = np.array([2.0, -1.0])
TRUE_ANCHORS = {"A": (0.0, 0.0), "B": (10.0, 0.0), "C": (5.0, 8.0)}


def rerun_binary() -> str | None:
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else shutil.which("rerun")


class _Still:
    """Enough of an estimator for the metrics: a name and stats."""

    name = "fake"
    stats = EstimatorStats(ranges_used=30)


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def fake_result(with_truth: bool = True) -> RunResult:
    """Truth on a circle; the estimator's path and anchors are the truth seen in a frame
    rotated by -30 degrees and shifted, so aligning it back must give exact agreement."""
    t = np.linspace(0.0, 60.0, 301)
    xy = np.column_stack([5 + 6 * np.cos(t / 10), 3 + 6 * np.sin(t / 10)])
    truth = Trajectory(t, np.column_stack([xy, t / 10 + math.pi / 2]))
    to_est = Rigid2D(_rot(-ANGLE), SHIFT)  # p_est = R p_true + t
    est_xy = to_est.apply(xy)
    est = Trajectory(t, np.column_stack([est_xy, t / 10]))
    anchors = {a: AnchorEstimate(to_est.apply(np.array(p)[None])[0], np.diag([0.04, 0.01]))
               for a, p in TRUE_ANCHORS.items()}
    estimate = Estimate(60.0, est.poses[-1], None, anchors)
    ranges = [RangeEvent(float(tt), a, float(np.hypot(*(truth.positions_at([tt])[0] - TRUE_ANCHORS[a]))))
              for tt in t[::10] for a in TRUE_ANCHORS]
    gt = GroundTruth(truth, dict(TRUE_ANCHORS)) if with_truth else None
    source = Source(SourceMeta("fake", ground_truth=gt, description="hand-made"))
    rec = TrajectoryRecorder()
    for tt, p in zip(est.t, est.poses):
        rec.append(tt, p)
    run = EstimatorRun("fake", _Still(), online=rec, final=est, final_estimate=estimate,
                       latencies_s=[1e-4] * 301, wall_s=0.03, stream_hash="abc")
    return RunResult(source, {"fake": run}, ranges, 0.0, 60.0, 301 + len(ranges))


def test_ellipse_is_two_sigma_along_the_principal_axes():
    ring = ellipse_points([1.0, 2.0], np.diag([4.0, 1.0]))
    assert ring.shape[1] == 2 and np.allclose(ring[0], ring[-1])
    assert np.isclose(ring[:, 0].max() - 1.0, 4.0) and np.isclose(ring[:, 1].max() - 2.0, 2.0, atol=1e-2)
    assert ellipse_points([0, 0], None) is None
    assert ellipse_points([0, 0], np.array([[1.0, 0.0], [0.0, -1.0]])) is None


def test_covariance_rotates_with_the_alignment():
    T = Rigid2D(_rot(math.pi / 2), np.zeros(2))
    c = rotate_cov(T, np.diag([4.0, 1.0]))
    assert np.allclose(c, np.diag([1.0, 4.0]))
    assert rotate_cov(T, np.full((2, 2), np.nan)) is None


def test_view_undoes_the_frame_the_estimator_chose():
    (v,) = estimator_views(fake_result())
    assert v.T.angle == pytest.approx(ANGLE, abs=1e-9)
    assert np.max(v.error) < 1e-9
    for a in v.anchors:
        assert np.allclose(a.xy, TRUE_ANCHORS[a.id], atol=1e-9)
        # the estimator's x-axis variance lies along the truth frame's +30 degree direction
        d = _rot(ANGLE) @ np.array([1.0, 0.0])
        assert d @ a.cov @ d == pytest.approx(0.04)
    assert len(v.residuals) == len(v.residual_t) > 0
    assert np.max(np.abs(v.residuals)) < 1e-9


def test_view_without_truth_keeps_the_estimators_frame():
    (v,) = estimator_views(fake_result(with_truth=False))
    assert np.allclose(v.T.R, np.eye(2)) and v.error is None
    assert len(v.anchors) == 3


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    return struct.unpack(">II", data[16:24])


@pytest.mark.parametrize("with_truth", [True, False])
def test_png_is_a_readable_image(tmp_path, with_truth):
    from rosam.report.figure import write_report_png

    res = fake_result(with_truth)
    p = write_report_png(tmp_path / "r.png", estimator_views(res), res.source.meta, "test")
    w, h = _png_size(p)
    assert w >= 1200 and h >= 700
    assert 20_000 < p.stat().st_size < 3_000_000


@pytest.mark.parametrize("with_truth", [True, False])
def test_recording_verifies(tmp_path, with_truth):
    from rosam.report.recording import write_recording

    res = fake_result(with_truth)
    p = write_recording(tmp_path / "c.rrd", estimator_views(res), res.source.meta, 0.0, 60.0)
    assert p.stat().st_size > 1000
    exe = rerun_binary()
    if exe is None:
        pytest.skip("no rerun CLI to verify with")
    out = subprocess.run([exe, "rrd", "verify", str(p)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_markdown_has_every_metric_and_the_versions():
    res = fake_result()
    metrics = add_stream_hash(run_metrics(res), res)
    rows = metrics_rows(metrics)
    assert [r[0] for r in rows[1:]] == [r[0] for r in METRIC_ROWS]
    assert rows[0] == ["metric", "fake"]
    from rosam.config import Config

    md = report_markdown(metrics, res.source.meta, Config(), None, {"ekf": "cannot be imported: x"})
    for word in ["ATE online (m)", "anchor RMSE (m)", "| A |", "numpy", "gtsam", "rerun-sdk", "python",
                 "`ekf` (cannot be imported", "report.png", "identical for every estimator", '"run"']:
        assert word in md, word
    assert set(versions()) >= {"python", "rosam", "numpy", "gtsam", "rerun-sdk"}
