"""The palette (``rosam.report.palette``) turned into rerun archetypes, shared by compare.rrd
and the live viewer so both draw an estimator, an anchor and an ellipse the same way.

Every size is in UI points (``rr.Radius.ui_points``: a radius, so half the width), so a
trajectory stays a thin line on a 5 m field and a 500 m one alike. rerun's Ellipses2D has no
rotation, so a 2-sigma ellipse is drawn as its outline, a closed line strip.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rosam.report.geometry import ellipse_points
from rosam.report.palette import POINT_PT, TRUTH_COLOR, WIDTH_PT, kind_color, legend_markdown, rgb


def radius(rr, width_pt: float):
    return rr.Radius.ui_points(0.5 * width_pt)


def rgba(hex_color: str, alpha: int = 255) -> list[int]:
    return rgb(hex_color) + [alpha]


def path(rr, xy, color: str, kind: str, draw_order: float = 2.0, alpha: int = 255):
    """A trajectory of one kind (online, final, refined; or truth) as one line strip."""
    c = TRUTH_COLOR if kind == "truth" else kind_color(color, kind)
    return rr.LineStrips2D([np.asarray(xy, dtype=float)], colors=[rgba(c, alpha)],
                           radii=[radius(rr, WIDTH_PT[kind])], draw_order=draw_order)


def anchor_points(rr, xy, ids, color: str, labelled: bool, truth: bool = False, draw_order: float = 6.0):
    """Small anchor markers; labelled only where asked, so one id is never written twice."""
    size = POINT_PT["true_anchor" if truth else "anchor"]
    return rr.Points2D(np.asarray(xy, dtype=float).reshape(-1, 2), labels=list(ids) if labelled else None,
                       show_labels=labelled, colors=[rgba(color)], radii=[radius(rr, size)], draw_order=draw_order)


def ellipses(rr, centres_covs, color: str, draw_order: float = 5.0, nsigma: float = 2.0, n: int = 48):
    """Rotated nsigma ellipses as closed line strips; None when no covariance is drawable."""
    rings = [r for r in (ellipse_points(xy, cov, nsigma=nsigma, n=n) for xy, cov in centres_covs) if r is not None]
    if not rings:
        return None
    return rr.LineStrips2D(rings, colors=[rgba(color)], radii=[radius(rr, WIDTH_PT["ellipse"])],
                           draw_order=draw_order)


def series_line(rr, color: str, name: str, kind: str = "final"):
    return rr.SeriesLines(colors=[rgb(kind_color(color, kind))], names=name,
                          widths=[WIDTH_PT["series"]])


def series_points(rr, color: str, name: str):
    return rr.SeriesPoints(colors=[rgb(color)], names=name, marker_sizes=[POINT_PT["series"]])


def legend(rr, entries: list[tuple[str, str]], notes: Sequence[str] = ()):
    return rr.TextDocument(legend_markdown(entries, notes), media_type=rr.MediaType.MARKDOWN)
