"""The live view: the map (ground truth when given, each estimator's trail, pose with its
2-sigma ellipse, anchors with theirs), position error, innovations per anchor, ranges used
and rejected, in the palette and layout of ``rosam.report.palette`` / ``viewer_layout``.

Several tags: each estimator draws every tag in its colour, one entity per tag
(``map/NAME/tag_ID/...``: trail, pose labelled ``NAME ID``, ellipse; its innovations and counts
under ``innovation/NAME/tag_ID`` and ``ranges/NAME/tag_ID``). A stream that names no tag keeps
the one-robot paths (``map/NAME/...``). The estimated anchors are drawn from each estimator's
first tag only (every tag's copy maps the same anchors: thirty tags' would bury the map), and
the error against ``--gt`` is the first tag's (a --gt file is one path).

``make_viewer("none")`` gives a viewer that does nothing, so the loop never asks
``if visualize:``. rerun is imported only for ``web`` / ``spawn``. A viewer error disables the
viewer with one message; it never stops the estimators. What is sent is bounded so a modest
machine's browser keeps up: a trail of at most ``viewer_trail`` points (one per
``viewer_trail_step_s``) redrawn ``viewer_trail_hz`` times a second, the pose, its ellipse and
every series at most ``viewer_pose_hz`` times a second, anchors once a second.
"""
from __future__ import annotations

import math
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rosam.core.errors import RosamError
from rosam.live.viewer_layout import TIMELINE, blueprint, legend
from rosam.report import rerun_style as style
from rosam.report.palette import POINT_PT, TRUTH_COLOR, estimator_color, shades
from rosam.results import robot_file_id

ALIGN_EVERY_S = 5.0  # how often the truth alignment is refitted (frames without known anchors)
TRUTH_POLL_S = 2.0
BATCH_S = 0.25  # the SDK sends what was logged this often  # a --gt file written later (or rewritten) is picked up this often


class NullViewer:
    def anchors(self, known) -> None: ...
    def ranges(self, t: float, events) -> None: ...
    def pose(self, name: str, estimate, stats=None, robot: str | None = None) -> None: ...
    def close(self) -> None: ...


@dataclass
class Track:
    """One estimator's state in the view, for one tag (``robot``; None: a stream naming none)."""

    color: str
    trail: deque
    path: str = ""  # the entity path under which its map parts go (map/NAME or map/NAME/tag_ID)
    label: str = ""
    sub: str = ""  # "" or "/tag_ID": where its series go under innovation/NAME and ranges/NAME
    first: bool = True  # the estimator's first tag: its anchors are drawn, its error is scored
    last: object = None  # the Estimate before the newest batch: innovations are against it
    due: dict = field(default_factory=dict)  # what -> data time it may be sent again
    counts: tuple | None = None  # (t, used, rejected) at the last rate sample
    pairs: deque = field(default_factory=lambda: deque(maxlen=3000))  # (est xy, truth xy) for alignment
    T: object = None  # Rigid2D onto the truth, None: identity
    anchor_shade: dict = field(default_factory=dict)


class RerunViewer(NullViewer):
    def __init__(self, mode: str, live, names: list[str], host: str = "127.0.0.1", truth: str | None = None,
                 err=sys.stderr):
        try:
            import rerun as rr
            import rerun.blueprint as rrb
        except ImportError:
            raise RosamError("the viewer needs rerun-sdk: pip install 'rerun-sdk>=0.41,<0.42'") from None
        self.rr, self.live, self.names, self.err = rr, live, list(names), err
        self.truth_path = Path(truth) if truth else None
        self.truth, self.truth_mtime, self.truth_anchors = None, None, {}
        self._load_truth()
        # chunks of a quarter second: many tiny chunks are what slows a browser's ingest most
        self.rec = rr.RecordingStream("rosam_live", send_properties=False,
                                      batcher_config=rr.ChunkBatcherConfig(flush_tick=BATCH_S))
        bp = blueprint(rrb, self.truth_path is not None)
        self.web = None
        if mode == "spawn":
            self.rec.spawn(default_blueprint=bp)
        else:
            from rosam.live.viewer_server import serve_web
            self.web = serve_web(rr, self.rec, host, live.viewer_grpc_port, live.viewer_web_port,
                                 live.viewer_memory_limit, bp, err)
            print(f"rosam live: web viewer at {self.web.url}", file=err, flush=True)
        self.tracks: dict[tuple[str, str | None], Track] = {}  # (estimator, tag) -> its track, as tags appear
        self.robots: list = []  # the tags drawn so far, in order
        self.known: list = []
        self.t0: float | None = None
        self.ok = True
        self._truth_due = 0.0
        self._log_legend()
        self._log_truth()

    # ------------------------------------------------------------------ protocol
    def _guard(self, fn, *a):
        if not self.ok:
            return
        try:
            fn(*a)
        except Exception as e:  # noqa: BLE001 - the view is optional, the estimates are not
            self.ok = False
            print(f"rosam live: viewer disabled after an error: {e}", file=self.err, flush=True)

    def anchors(self, known) -> None:
        self._guard(self._anchors, known)

    def ranges(self, t, events) -> None:
        self._guard(self._ranges, t, events)

    def pose(self, name, estimate, stats=None, robot=None) -> None:
        self._guard(self._pose, name, estimate, stats, robot)

    def close(self) -> None:
        try:
            self.rec.flush()
        except Exception:  # noqa: BLE001 - closing must not fail the run
            pass
        if self.web is not None:
            self.web.close()

    # ------------------------------------------------------------------ helpers
    def _time(self, t: float) -> None:
        if self.t0 is None:
            self.t0 = t
        self.rec.set_time(TIMELINE, duration=max(0.0, t - self.t0))

    @staticmethod
    def _due(track: Track, what: str, t: float, every: float) -> bool:
        if t < track.due.get(what, -math.inf):
            return False
        track.due[what] = t + every
        return True

    def _aligned(self) -> bool:
        return len(self.known) < 2  # without two known anchors each estimator picks its own frame

    def _log_legend(self) -> None:
        lv = self.live
        note = (f"trail: the last {lv.viewer_trail} points, one per {lv.viewer_trail_step_s:g} s, redrawn "
                f"{lv.viewer_trail_hz:g}/s; poses and series at most {lv.viewer_pose_hz:g}/s")
        entries, notes = legend(self.names, self.truth_path is not None, self._aligned(), note)
        self.rec.log("legend", style.legend(self.rr, entries, notes), static=True)

    # ------------------------------------------------------------------ truth
    def _load_truth(self) -> None:
        from rosam.core.tum import read_tum
        from rosam.live.anchors_file import load_anchors
        p = self.truth_path
        if p is None or not p.exists() or p.stat().st_mtime == self.truth_mtime:
            return
        self.truth_mtime = p.stat().st_mtime
        try:
            traj = read_tum(p)
        except (OSError, ValueError) as e:
            print(f"rosam live: cannot read ground truth {p}: {e}", file=self.err, flush=True)
            return
        self.truth = traj if len(traj) >= 2 else None
        side = p.with_name(p.name + ".anchors")  # as `rosam sim-device --gt` writes it
        self.truth_anchors = {a.id: (a.x, a.y) for a in load_anchors(str(side), 0.0)} if side.exists() else {}

    def _log_truth(self) -> None:
        rr = self.rr
        if self.truth is not None:
            self.rec.log("map/truth/path", style.path(rr, self.truth.xy, TRUTH_COLOR, "truth", draw_order=1.0,
                                                      alpha=160), static=True)
        if self.truth_anchors:
            ids = sorted(self.truth_anchors)
            self.rec.log("map/truth/anchors", style.anchor_points(rr, [self.truth_anchors[a] for a in ids], ids,
                                                                  TRUTH_COLOR, labelled=True, truth=True,
                                                                  draw_order=7.0), static=True)

    def _poll_truth(self, t: float) -> None:
        if self.truth_path is None or t < self._truth_due:
            return
        self._truth_due = t + TRUTH_POLL_S
        before = self.truth_mtime
        self._load_truth()
        if self.truth_mtime != before:
            self._log_truth()
            self._log_anchor_labels()

    # ------------------------------------------------------------------ anchors and ranges
    def _anchors(self, known) -> None:
        self.known = list(known)
        self._log_legend()
        self._log_anchor_labels()

    def _log_anchor_labels(self) -> None:
        if self.known:  # labelled only when no true anchor already carries the id
            self.rec.log("map/anchors/known", style.anchor_points(
                self.rr, [[a.x, a.y] for a in self.known], [a.id for a in self.known], TRUTH_COLOR,
                labelled=not self.truth_anchors, truth=True, draw_order=7.0), static=True)

    def _ranges(self, t, events) -> None:
        self._time(t)
        every = 1.0 / self.live.viewer_pose_hz
        for e in events:
            if not hasattr(e, "anchor"):
                continue
            for (name, robot), tr in self.tracks.items():
                if robot != e.robot:
                    continue
                est = tr.last
                if est is None or e.anchor not in est.anchors:
                    continue
                if not self._due(tr, f"innovation/{e.anchor}", t, every):
                    continue
                a = np.asarray(est.anchors[e.anchor].xy, dtype=float)[:2]
                predicted = float(est.calibration.predict(e.anchor, math.dist(est.pose[:2], a)))
                self._scalar(tr, f"innovation/{name}{tr.sub}/{e.anchor}", e.range - predicted,
                             f"{tr.label} {e.anchor}", self._anchor_color(tr, e.anchor))

    def _anchor_color(self, tr: Track, anchor: str) -> str:
        if anchor not in tr.anchor_shade:
            tr.anchor_shade[anchor] = shades(tr.color, 4)[len(tr.anchor_shade) % 4]
        return tr.anchor_shade[anchor]

    def _scalar(self, tr: Track, path: str, value: float, name: str, color: str, points: bool = False) -> None:
        if f"style:{path}" not in tr.due:
            tr.due[f"style:{path}"] = math.inf
            archetype = style.series_points(self.rr, color, name) if points else style.series_line(self.rr, color, name)
            self.rec.log(path, archetype, static=True)
        self.rec.log(path, self.rr.Scalars(float(value)))

    # ------------------------------------------------------------------ poses
    def _track(self, name: str, robot) -> Track | None:
        if name not in self.names:
            return None
        tr = self.tracks.get((name, robot))
        if tr is None:
            if robot not in self.robots:
                self.robots.append(robot)
            sub = "" if robot is None else f"/tag_{robot_file_id(robot)}"
            tr = Track(estimator_color(name, self.names), deque(maxlen=self.live.viewer_trail), f"map/{name}{sub}",
                       name if robot is None else f"{name} {robot}", sub, robot == self.robots[0])
            self.tracks[(name, robot)] = tr
        return tr

    def _pose(self, name, est, stats, robot=None) -> None:
        tr = self._track(name, robot)
        if tr is None:
            return
        rr, lv, t = self.rr, self.live, float(est.t)
        self._time(t)
        self._poll_truth(t)
        tr.last = est
        xy = np.asarray(est.pose[:2], dtype=float)
        if self._due(tr, "point", t, lv.viewer_trail_step_s):
            tr.trail.append(xy)
        if len(tr.trail) >= 2 and self._due(tr, "trail", t, 1.0 / lv.viewer_trail_hz):
            self.rec.log(f"{tr.path}/trail", style.path(rr, np.array(tr.trail), tr.color, "final"))
        if self._due(tr, "pose", t, 1.0 / lv.viewer_pose_hz):
            # the pose marker carries the estimator's name (and the tag's) in its colour: the map's own legend
            self.rec.log(f"{tr.path}/pose", rr.Points2D([xy], colors=[style.rgba(tr.color)], labels=[tr.label],
                                                         show_labels=True, draw_order=8.0,
                                                         radii=[style.radius(rr, POINT_PT["pose"])]))
            cov = None if est.cov is None else np.asarray(est.cov, dtype=float)[:2, :2]
            ring = style.ellipses(rr, [(xy, cov)], tr.color, draw_order=8.0)
            if ring is not None:
                self.rec.log(f"{tr.path}/pose_2sigma", ring)
            if tr.first:
                self._error(name, tr, t, xy)
        if tr.first and est.anchors and self._due(tr, "anchors", t, 1.0):
            self._estimated_anchors(name, tr, est)
        if stats is not None and self._due(tr, "counts", t, 1.0):
            self._counts(name, tr, t, stats)

    def _estimated_anchors(self, name: str, tr: Track, est) -> None:
        ids = sorted(est.anchors)
        labelled = not self.known and not self.truth_anchors and name == self.names[0]
        xy = [np.asarray(est.anchors[i].xy, dtype=float)[:2] for i in ids]
        self.rec.log(f"map/{name}/anchors", style.anchor_points(self.rr, xy, ids, tr.color, labelled))
        rings = style.ellipses(self.rr, [(p, est.anchors[i].cov) for p, i in zip(xy, ids)], tr.color)
        if rings is not None:
            self.rec.log(f"map/{name}/anchors_2sigma", rings)

    def _counts(self, name: str, tr: Track, t: float, stats) -> None:
        now = (t, stats.ranges_used, stats.ranges_rejected)
        if tr.counts is not None and t > tr.counts[0]:
            dt = t - tr.counts[0]
            self._scalar(tr, f"ranges/{name}{tr.sub}/used", (now[1] - tr.counts[1]) / dt, f"{tr.label} used", tr.color)
            self._scalar(tr, f"ranges/{name}{tr.sub}/rejected", (now[2] - tr.counts[2]) / dt, f"{tr.label} rejected",
                         style.kind_color(tr.color, "refined"), points=True)
        tr.counts = now

    def _error(self, name: str, tr: Track, t: float, xy: np.ndarray) -> None:
        g = self.truth
        if g is None or not g.t[0] <= t <= g.t[-1]:
            return
        ref = g.positions_at([t])[0]
        if self._aligned():
            from rosam.metrics import align_rigid_2d
            tr.pairs.append((xy, ref))
            if len(tr.pairs) >= 10 and self._due(tr, "align", t, ALIGN_EVERY_S):
                est_xy, ref_xy = (np.array(v) for v in zip(*tr.pairs))
                tr.T = align_rigid_2d(est_xy, ref_xy)
            if tr.T is None:
                return
            xy = tr.T.apply(xy[None])[0]
        self._scalar(tr, f"error/{name}", float(np.hypot(*(xy - ref))), name, tr.color)


def make_viewer(mode: str, live, names: list[str] = (), host: str = "127.0.0.1", truth: str | None = None,
                err=sys.stderr):
    if mode == "none":
        return NullViewer()
    if mode in ("web", "spawn"):
        return RerunViewer(mode, live, list(names), host, truth, err)
    raise RosamError(f"unknown viewer '{mode}'; use web, spawn or none")
