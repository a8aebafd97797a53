"""The smoother's range noise, taken from the data for ranges that state no sigma.

Each range the gate accepts gives two numbers: its innovation y (the range minus the one the
estimate predicted before it) and, after the window's update that took it, its residual r. For
a linear Gaussian update of a range of noise R and predicted variance S = H P H^T + R:
E[y^2] = S and E[r^2] = R^2 / S, so R = sqrt(E[y^2] E[r^2]) whatever P is. The smoother's P
for this would be the joint pose-anchor marginal, which it does not keep (its gate's isotropic
S leaves out the correlation and overstates the state's share several times: taking it off
left the floor on sims). Both spreads are measured robustly (rosam.core.range_noise: the MAD,
blind to outliers the gate lets through) over the latest ``range.sigma_window`` ranges.

Samples come from the gate only (anchors.py): an anchor's first gate_after_s in the graph,
the start-up batch, stated sigmas and lockout pass-throughs give none. With
``range.sigma_from_data = "use"`` (the default) new ranges get the estimate; factors already in the window
keep the sigma they were made with, and the whole-log batch restates every range with the
final estimate. (Waiting until an anchor's marginal was below the prior noise kept the early
innovations out on Plaza1, but an anchor's marginal is relative to the gauge: on an 80 m field
it stayed at 1.7 m and no sample was ever taken.)
"""
from __future__ import annotations

import math

from rosam.core.range_noise import AdaptiveRangeSigma

from .graph import X

EVERY = 30  # the spreads re-estimated every 30th sample (a median of the window each: ~20 us)


class RangeNoise:
    """``range.sigma_from_data``: "use" (new ranges get the estimate), "report" (it is only
    reported, in stats.extra["range_sigma_estimate_m"]; ranges get range.sigma) or "off"."""

    def __init__(self, cfg, stats):
        """``cfg``: the [rosam.range] settings."""
        self.cfg, self.stats = cfg, stats
        self.use = cfg.sigma_from_data == "use"
        self.on = cfg.sigma_from_data != "off"
        self.sigma = cfg.sigma  # what a new range gets
        self.estimate: float | None = None  # the data's, once there are enough samples
        self._prior = AdaptiveRangeSigma(cfg.sigma, cfg.sigma_window, 0.0, math.inf, enabled=self.on, every=EVERY)
        self._post = AdaptiveRangeSigma(cfg.sigma, cfg.sigma_window, 0.0, math.inf, enabled=self.on, every=EVERY)
        self._pending: list = []  # (record, innovation) awaiting the update that takes it
        stats.extra["range_sigma_m"] = float(self.sigma)

    @property
    def ready(self) -> bool:
        """Whether there is an estimate from the data by now."""
        return self._prior.estimated and self._post.estimated

    def innovation(self, rec, y: float) -> None:
        """An accepted range's innovation; its residual follows after the next update."""
        if self.on:
            self._pending.append((rec, y))

    def after_update(self, isam, anchors, track) -> None:
        """The residuals of the ranges the update took, at its estimate (the newest keyframe's
        as the window has just read it into ``track``)."""
        pending, self._pending = self._pending, []
        if isam is None or not pending:
            return
        before = self._post.samples
        newest = len(track) - 1
        for rec, y in pending:
            r = _residual(isam, anchors, rec, track.kf_pose[newest] if rec.k == newest else None)
            if r is None:
                continue
            self._prior.add(y)
            self._post.add(r)
        after = self._post.samples
        if not self.ready or after // EVERY == before // EVERY:
            return  # the spreads are re-estimated every EVERY samples: nothing new yet
        s = math.sqrt(self._prior.sigma * self._post.sigma)
        self.estimate = min(max(s, self.cfg.sigma_min), self.cfg.sigma_max)
        self.stats.extra["range_sigma_estimate_m"] = float(self.estimate)
        self.stats.extra["range_sigma_samples"] = self._post.samples
        self.stats.extra["innovation_sigma_m"] = float(self._prior.sigma)
        self.stats.extra["residual_sigma_m"] = float(self._post.sigma)
        if self.use:
            self.sigma = self.estimate
            self.stats.extra["range_sigma_m"] = float(self.sigma)

    def restate(self, records) -> None:
        """Before the whole-log batch (refine.py), when the estimate is used: every range that
        stated no sigma takes the final estimate in place of the one it was placed with, the
        rest of its sigma (partial odometry, held scale) kept: the batch weighs the log by what
        the data says in the end, not by what it said while the estimate was forming."""
        if not (self.use and self.ready):
            return
        s2 = self.sigma ** 2
        for rec in records:
            if rec.noise is not None:
                rec.sigma = math.sqrt(max(rec.sigma ** 2 - rec.noise ** 2, 0.0) + s2)
                rec.noise = self.sigma


def _residual(isam, anchors, rec, pose=None) -> float | None:
    if pose is None:
        try:
            p = isam.calculateEstimatePose2(X(rec.k))
        except (RuntimeError, ValueError, IndexError):  # marginalised or a rebuilt window: no sample
            return None
        pose = (p.x(), p.y(), p.theta())
    px, py, th = pose
    c, s_ = math.cos(th), math.sin(th)
    ax, ay = anchors.xy[rec.anchor]
    scale, bias = anchors.calib[anchors.key(rec.anchor)]
    ox, oy = rec.offset
    d = math.hypot(px + c * ox - s_ * oy - ax, py + s_ * ox + c * oy - ay)
    r = rec.z - (scale * d + bias)
    return r if math.isfinite(r) else None
