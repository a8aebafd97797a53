"""report.png: the map (truth, each estimator's path, anchors with 2-sigma ellipses), the
position error over time, the relative pose error over time and the range residual
histograms, in one figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rosam.core.errors import RosamError
from rosam.report.geometry import EstimatorView, ellipse_points, truth_path
from rosam.report.palette import KIND_DASH, POINT_PT, TRUTH_COLOR, WIDTH_PT, kind_color

RESIDUAL_CLIP_M = 3.0  # the histogram's span; outliers beyond it are counted, not drawn


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise RosamError("report.png needs matplotlib: pip install matplotlib") from None
    return Figure, FigureCanvasAgg


def _rms(e) -> float:
    return float(np.sqrt(np.mean(np.square(e)))) if e is not None and len(e) else float("nan")


def _far_behind(views: list[EstimatorView], ratio: float = 4.0) -> set[str]:
    """Estimators whose error is many times the best one's (dead reckoning, a diverged
    filter): drawn faint so they do not hide the paths worth comparing."""
    errs = {v.name: _rms(v.error) for v in views}
    finite = [e for e in errs.values() if np.isfinite(e) and e > 0]
    if len(finite) < 2:
        return set()
    return {n for n, e in errs.items() if np.isfinite(e) and e > ratio * min(finite)}


ROBOT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")  # one per robot, in every estimator's colour


def _draw_map(ax, views: list[EstimatorView], meta) -> None:
    gt = meta.ground_truth
    if gt is not None and len(gt.trajectory):
        xy = truth_path(gt)
        ax.plot(xy[:, 0], xy[:, 1], color=TRUTH_COLOR, lw=WIDTH_PT["truth"], alpha=0.6, label="ground truth",
                zorder=1)
    faint = _far_behind(views)
    # the most accurate path on top: a worse one drawn over it would hide the comparison
    rank = {v.name: i for i, v in enumerate(sorted(views, key=lambda v: -_rms(v.error) if np.isfinite(_rms(v.error))
                                                   else 0.0))}
    for r, traj in (gt.robots.items() if gt is not None else ()):
        ax.plot(traj.xy[:, 0], traj.xy[:, 1], color=TRUTH_COLOR, lw=WIDTH_PT["truth"], alpha=0.6, zorder=1)
    for v in views:
        if v.robot_paths:  # several robots: a path each, a marker per robot
            for i, (r, xy) in enumerate(v.robot_paths.items()):
                ax.plot(xy[:, 0], xy[:, 1], color=kind_color(v.color, v.label), ls=KIND_DASH[v.label],
                        lw=WIDTH_PT[v.label], marker=ROBOT_MARKERS[i % len(ROBOT_MARKERS)],
                        markevery=max(len(xy) // 12, 1), ms=5, label=f"{v.name} robot {r or 'default'} ({v.label})",
                        zorder=2)
        xy = v.aligned(v.best) if not v.robot_paths else np.zeros((0, 2))
        if len(xy):
            lw = WIDTH_PT[v.label]
            ax.plot(xy[:, 0], xy[:, 1], color=kind_color(v.color, v.label), ls=KIND_DASH[v.label],
                    lw=0.6 * lw if v.name in faint else lw, alpha=0.45 if v.name in faint else 1.0,
                    label=f"{v.name} ({v.label})", zorder=1.5 if v.name in faint else 2 + 0.1 * rank[v.name])
        for a in v.anchors:
            ax.plot(*a.xy, marker="o", ms=POINT_PT["anchor"], color=v.color, mec="white", mew=0.6, ls="none",
                    zorder=4)
            ring = ellipse_points(a.xy, a.cov)
            if ring is not None:
                ax.plot(ring[:, 0], ring[:, 1], color=v.color, lw=WIDTH_PT["ellipse"], zorder=3)
    true_anchors = gt.anchors if gt is not None else {a.id: (a.x, a.y) for a in meta.known_anchors}
    for aid, (x, y) in sorted(true_anchors.items()):
        ax.plot(x, y, marker="^", ms=2 * POINT_PT["true_anchor"], color=TRUTH_COLOR, mfc="none", mew=1.4,
                ls="none", zorder=5)
        ax.annotate(aid, (x, y), xytext=(6, 6), textcoords="offset points", fontsize=9, color=TRUTH_COLOR)
    # proxy artists so the legend explains the markers once, not once per estimator
    if true_anchors:
        ax.plot([], [], marker="^", ms=2 * POINT_PT["true_anchor"], color=TRUTH_COLOR, mfc="none", ls="none",
                label="true anchor" if gt is not None else "known anchor")
    if any(v.anchors for v in views):
        ax.plot([], [], marker="o", color="grey", ls="-", lw=1.0, label="estimated anchor, 2σ")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    frame = "aligned onto ground truth (as for ATE)" if gt is not None else "estimators' own frame, no ground truth"
    ax.set_title(f"map: {frame}", fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9, framealpha=0.85)


def _draw_errors(ax, views: list[EstimatorView], has_gt: bool) -> None:
    ax.set_title("position error over time", fontsize=11)
    if not has_gt:
        ax.text(0.5, 0.5, "no ground truth", ha="center", va="center", transform=ax.transAxes, color="grey")
        ax.set_axis_off()
        return
    for v in views:
        if v.error is not None and len(v.error):
            ax.plot(v.error_t, v.error, color=kind_color(v.color, v.label), lw=WIDTH_PT["series"],
                    ls=KIND_DASH[v.label], label=f"{v.name} {v.label}: ATE {_rms(v.error):.2f} m")
        if v.online_error is not None and len(v.online_error) and not v.online_is_best:
            ax.plot(v.online_error_t, v.online_error, color=kind_color(v.color, "online"), lw=WIDTH_PT["series"],
                    ls=KIND_DASH["online"],
                    label=f"{v.name} online: ATE {_rms(v.online_error):.2f} m")
    ax.set_xlabel("time since start (s)")
    rms = [_rms(v.error) for v in views if v.error is not None and len(v.error)]
    rms = [r for r in rms if np.isfinite(r) and r > 0]
    if rms and max(rms) > 8 * min(rms):
        # errors an order of magnitude apart: a log axis keeps the good estimators visible
        ax.set_yscale("log")
        ax.set_ylabel("error (m, log scale)")
    else:
        ax.set_ylabel("error (m)")
        ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=2, framealpha=0.85)


def _draw_rpe(ax, views: list[EstimatorView]) -> None:
    """Translational RPE of each pair over time: where the motion, not the frame, went wrong."""
    drawn = [v for v in views if v.rpe is not None and len(v.rpe)]
    ax.set_title(f"relative pose error per {drawn[0].rpe_delta if drawn else 'stretch'} of path", fontsize=11)
    if not drawn:
        ax.text(0.5, 0.5, "no RPE: too short a path", ha="center", va="center", transform=ax.transAxes,
                color="grey")
        ax.set_axis_off()
        return
    for v in drawn:
        ax.plot(v.rpe_t, v.rpe, color=kind_color(v.color, v.label), lw=WIDTH_PT["series"], ls=KIND_DASH[v.label],
                label=f"{v.name} {v.label}: RMSE {_rms(v.rpe):.2f} m")
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("translation error (m)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=2, framealpha=0.85)


def _draw_residuals(ax, views: list[EstimatorView]) -> None:
    ax.set_title("range residuals z - predicted (final trajectory and map)", fontsize=11)
    drawn = [v for v in views if v.residuals.size]
    if not drawn:
        ax.text(0.5, 0.5, "no estimator estimated anchors", ha="center", va="center",
                transform=ax.transAxes, color="grey")
        ax.set_axis_off()
        return
    # the span follows the bulk of the residuals (99th percentile), capped so outliers do not
    # squash the histogram into one bin
    span = float(np.percentile(np.abs(np.concatenate([v.residuals for v in drawn])), 99))
    clip = min(RESIDUAL_CLIP_M, max(0.25, 1.2 * span))
    n = max(len(v.residuals) for v in drawn)
    bins = np.linspace(-clip, clip, int(np.clip(np.sqrt(n), 20, 60)) + 1)
    for v in drawn:
        r = v.residuals
        out = int(np.sum(np.abs(r) > clip))
        ax.hist(np.clip(r, -clip, clip), bins=bins, histtype="step", lw=1.4,
                color=v.color, density=True,
                label=f"{v.name}: mean {r.mean():+.2f}, std {r.std():.2f} m"
                + (f", {out} beyond ±{clip:.2g} m (piled at the edges)" if out else ""))
    ax.axvline(0.0, color=TRUTH_COLOR, lw=0.8, alpha=0.6)
    ax.set_xlabel("residual (m)")
    ax.set_ylabel("density")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)


def write_report_png(path: Path, views: list[EstimatorView], meta, title: str, dpi: int = 110) -> Path:
    Figure, FigureCanvasAgg = _matplotlib()
    fig = Figure(figsize=(16, 10), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.15, 1.0])
    _draw_map(fig.add_subplot(grid[:, 0]), views, meta)
    if meta.ground_truth is not None:
        _draw_errors(fig.add_subplot(grid[0, 1]), views, True)
        _draw_rpe(fig.add_subplot(grid[1, 1]), views)
        _draw_residuals(fig.add_subplot(grid[2, 1]), views)
    else:  # no error to plot: the residuals, the one check left, get the whole column
        _draw_residuals(fig.add_subplot(grid[:, 1]), views)
    fig.suptitle(title, fontsize=13)
    fig.savefig(path, dpi=dpi)
    return path
