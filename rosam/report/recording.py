"""compare.rrd: a rerun recording of a comparison, with a default blueprint: the map (truth,
each estimator's path growing over time, anchors with 2-sigma ellipses) beside time series
of position error and range residuals. Open it with ``rerun DIR/compare.rrd``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rosam.core.errors import RosamError
from rosam.report.geometry import TRUTH_COLOR, EstimatorView, ellipse_points, truth_path

TIMELINE = "t"  # seconds since the first event
GROWTH_STEPS = 400  # pieces a growing path is logged in
SEGMENT_POINTS = 40  # at most this many vertices per piece
PATH_POINTS = 3000  # at most this many vertices in a whole path
SERIES_POINTS = 4000  # at most this many samples per time series


def _rerun():
    try:
        import rerun as rr
        import rerun.blueprint as rrb
    except ImportError:
        raise RosamError("compare.rrd needs the rerun SDK: pip install 'rerun-sdk>=0.41,<0.42'") from None
    return rr, rrb


def _rgb(hex_color: str) -> list[int]:
    h = hex_color.lstrip("#")
    return [int(h[i:i + 2], 16) for i in (0, 2, 4)]


def _decimate(xy: np.ndarray, n: int = PATH_POINTS) -> np.ndarray:
    if len(xy) <= n:
        return xy
    idx = np.unique(np.linspace(0, len(xy) - 1, n).round().astype(int))
    return xy[idx]


def blueprint(rrb, names: list[str], has_gt: bool):
    series = [rrb.TimeSeriesView(origin="/residuals", name="range residuals (m)")]
    if has_gt:
        series.insert(0, rrb.TimeSeriesView(origin="/error", name="position error (m)"))
    return rrb.Blueprint(
        rrb.Horizontal(
            # everything up to the cursor: the online paths grow as time is scrubbed
            rrb.Spatial2DView(origin="/map", name="map", time_ranges=rrb.VisibleTimeRange(
                TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())),
            rrb.Vertical(*series),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def _log_truth(rec, rr, meta) -> None:
    gt = meta.ground_truth
    color = _rgb(TRUTH_COLOR)
    if gt is not None and len(gt.trajectory):
        rec.log("map/truth/path", rr.LineStrips2D([_decimate(truth_path(gt), 4 * PATH_POINTS)],
                                                  colors=[color + [110]], radii=[0.15], draw_order=1.0),
                static=True)
    anchors = gt.anchors if gt is not None else {a.id: (a.x, a.y) for a in meta.known_anchors}
    if anchors:
        ids = sorted(anchors)
        rec.log("map/truth/anchors", rr.Points2D([anchors[a] for a in ids], labels=ids, colors=[color],
                                                 radii=[0.6], draw_order=5.0), static=True)


def _log_growing_path(rec, rr, v: EstimatorView, t0: float) -> None:
    """The online path as the estimator knew it at each moment, drawn in the final alignment
    so it overlays the truth. Each step logs only the piece driven since the last step; the
    map view shows everything up to the time cursor, so the path grows and the file stays
    linear in the run's length."""
    if len(v.online) < 2:
        return
    xy = v.aligned(v.online)
    t = v.online.t - t0
    color = _rgb(v.color)
    steps = np.unique(np.linspace(0, len(xy) - 1, min(GROWTH_STEPS, len(xy))).round().astype(int))
    for a, b in zip(steps[:-1], steps[1:]):
        rec.set_time(TIMELINE, duration=float(t[b]))
        rec.log(f"map/{v.name}/online", rr.LineStrips2D([_decimate(xy[a: b + 1], SEGMENT_POINTS)], colors=[color],
                                                       radii=[0.08], draw_order=2.0))


def _log_final(rec, rr, v: EstimatorView, t_end: float) -> None:
    color = _rgb(v.color)
    rec.set_time(TIMELINE, duration=t_end)
    if len(v.best):
        rec.log(f"map/{v.name}/{v.label}", rr.LineStrips2D([_decimate(v.aligned(v.best))], colors=[color + [200]],
                                                          radii=[0.12], draw_order=3.0))
    if v.anchors:
        rec.log(f"map/{v.name}/anchors", rr.Points2D([a.xy for a in v.anchors], labels=[a.id for a in v.anchors],
                                                     colors=[color], radii=[0.4], draw_order=6.0))
        rings = [r for r in (ellipse_points(a.xy, a.cov) for a in v.anchors) if r is not None]
        if rings:
            rec.log(f"map/{v.name}/anchors_2sigma", rr.LineStrips2D(rings, colors=[color], radii=[0.05],
                                                                   draw_order=6.0))


def _log_series(rec, rr, path: str, t, values, color: str, name: str, points: bool = False) -> None:
    if t is None or len(t) == 0:
        return
    style = (rr.SeriesPoints(colors=[_rgb(color)], names=name, marker_sizes=[1.5]) if points
             else rr.SeriesLines(colors=[_rgb(color)], names=name, widths=[1.5]))
    rec.log(path, style, static=True)
    t, values = np.asarray(t, dtype=float), np.asarray(values, dtype=float)
    if len(t) > SERIES_POINTS:
        keep = np.unique(np.linspace(0, len(t) - 1, SERIES_POINTS).round().astype(int))
        t, values = t[keep], values[keep]
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t)], columns=rr.Scalars.columns(scalars=values))


def write_recording(path: Path, views: list[EstimatorView], meta, t0: float, t_end: float,
                    application_id: str = "rosam_compare") -> Path:
    rr, rrb = _rerun()
    rec = rr.RecordingStream(application_id, send_properties=False)
    rec.save(str(path), default_blueprint=blueprint(rrb, [v.name for v in views], meta.ground_truth is not None))
    _log_truth(rec, rr, meta)
    for v in views:
        _log_growing_path(rec, rr, v, t0)
        _log_final(rec, rr, v, t_end - t0)
        _log_series(rec, rr, f"error/{v.name}/{v.label}", v.error_t, v.error, v.color, f"{v.name} {v.label}")
        if not v.online_is_best:
            _log_series(rec, rr, f"error/{v.name}/online", v.online_error_t, v.online_error, v.color, f"{v.name} online")
        _log_series(rec, rr, f"residuals/{v.name}", v.residual_t, v.residuals, v.color, v.name, points=True)
    rec.flush()
    rec.disconnect()
    return path
