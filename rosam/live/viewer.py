"""The live view: anchors, each estimator's trajectory and covariance, ranges over time.

``make_viewer("none")`` gives a viewer that does nothing, so the loop never asks
``if visualize:``. rerun is imported only for ``web`` / ``spawn``. A viewer error disables the
viewer with one message; it never stops the estimators.
"""
from __future__ import annotations

import sys
import time
from urllib.parse import quote

import numpy as np

from rosam.core.errors import RosamError
from rosam.report.geometry import ellipse_points


class NullViewer:
    def anchors(self, known) -> None: ...
    def ranges(self, t: float, events) -> None: ...
    def pose(self, name: str, estimate) -> None: ...
    def close(self) -> None: ...


class RerunViewer(NullViewer):
    TRAIL_EVERY_S = 0.2  # re-sending a long line strip per pose would cost more than the solve

    def __init__(self, mode: str, trail: int = 5000, err=sys.stderr):
        try:
            import rerun as rr
        except ImportError:
            raise RosamError("the viewer needs rerun-sdk: pip install 'rerun-sdk>=0.41,<0.42'") from None
        self.rr, self.trail_max, self.err = rr, trail, err
        rr.init("rosam_live", spawn=False)
        if mode == "spawn":
            rr.spawn()
        else:
            uri = rr.serve_grpc()
            rr.serve_web_viewer(open_browser=False, connect_to=uri)
            print(f"rosam live: web viewer at http://localhost:9090/?url={quote(uri, safe='')}", file=err, flush=True)
        self._trails: dict[str, list] = {}
        self._sent: dict[str, float] = {}
        self.ok = True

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

    def pose(self, name, estimate) -> None:
        self._guard(self._pose, name, estimate)

    def _anchors(self, known) -> None:
        if known:
            self.rr.log("world/anchors/known", self.rr.Points2D([[a.x, a.y] for a in known],
                                                                labels=[a.id for a in known], radii=0.15),
                        static=True)

    def _ranges(self, t, events) -> None:
        self.rr.set_time("time", duration=t)
        for e in events:
            if hasattr(e, "anchor"):
                self.rr.log(f"ranges/{e.anchor}", self.rr.Scalars(e.range))

    def _pose(self, name, est) -> None:
        rr = self.rr
        rr.set_time("time", duration=est.t)
        x, y = float(est.pose[0]), float(est.pose[1])
        rr.log(f"world/{name}/pose", rr.Points2D([[x, y]], radii=0.1))
        trail = self._trails.setdefault(name, [])
        trail.append((x, y))
        del trail[: max(0, len(trail) - self.trail_max)]
        ring = None if est.cov is None else ellipse_points((x, y), np.asarray(est.cov)[:2, :2], n=36)
        if ring is not None:
            rr.log(f"world/{name}/covariance", rr.LineStrips2D([ring]))
        wall = time.monotonic()
        if wall - self._sent.get(name, 0.0) >= self.TRAIL_EVERY_S:
            self._sent[name] = wall
            rr.log(f"world/{name}/trajectory", rr.LineStrips2D([trail]))
            if est.anchors:
                ids = sorted(est.anchors)
                rr.log(f"world/{name}/anchors", rr.Points2D([est.anchors[i].xy[:2] for i in ids], labels=ids))


def make_viewer(mode: str, trail: int = 5000, err=sys.stderr):
    if mode == "none":
        return NullViewer()
    if mode in ("web", "spawn"):
        return RerunViewer(mode, trail, err)
    raise RosamError(f"unknown viewer '{mode}'; use web, spawn or none")
