"""The live view's layout: the map large on the left; on the right, position error (when a
ground truth is given), innovations per anchor, ranges used and rejected per second, and
the legend. Series show the last ``SERIES_WINDOW_S`` so the browser draws a bounded amount."""
from __future__ import annotations

from rosam.report.palette import TRUTH_COLOR, estimator_color

TIMELINE = "time"  # seconds since the viewer started
SERIES_WINDOW_S = 60.0


def blueprint(rrb, has_truth: bool):
    start, end = rrb.TimeRangeBoundary.cursor_relative(seconds=-SERIES_WINDOW_S), rrb.TimeRangeBoundary.cursor_relative()
    recent = dict(time_ranges=rrb.VisibleTimeRange(TIMELINE, start=start, end=end))
    series = [
        rrb.TimeSeriesView(origin="/innovation", name="innovation per anchor: range - predicted (m)", **recent),
        rrb.TimeSeriesView(origin="/ranges", name="ranges used / rejected per s", **recent),
    ]
    if has_truth:
        series.insert(0, rrb.TimeSeriesView(origin="/error", name="position error vs ground truth (m)", **recent))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/map", name="map"),
            rrb.Vertical(*series, rrb.TextDocumentView(origin="/legend", name="legend"),
                         row_shares=[3] * len(series) + [2]),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # following: a browser opened late jumps to now instead of replaying from the start at 1x
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
    )


def legend(names: list[str], has_truth: bool, aligned: bool, trail_note: str):
    entries = []
    if has_truth:
        entries.append((TRUTH_COLOR, "ground truth path; anchors (labelled)"))
    else:
        entries.append((TRUTH_COLOR, "known anchors (labelled)"))
    for n in names:
        entries.append((estimator_color(n, names), f"**{n}**: trail, pose with 2-sigma ellipse, "
                                                   "anchors with 2-sigma ellipses; series: one shade per anchor"))
    notes = [trail_note, "innovation: a range minus the range predicted from the estimate before it",
             "several tags: each estimator draws each tag (its pose labelled with the tag's id), "
             "and its anchors and error as its first tag's copy has them"]
    if has_truth:
        notes.append("error after a rigid alignment on the path so far" if aligned
                     else "error in the known anchors' frame (no alignment)")
    return entries, notes
