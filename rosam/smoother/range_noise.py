"""The smoother's range noise, taken from the data: in metres for ranges that state no sigma,
as a factor on the stated sigma for those that do (a stated sigma is a prior, not the truth:
an acoustic modem's 0.75 m over 4 m of spread, a survey's 0.1 m over 1 m, or a UWB module's
0.5 m over 0.05 m).

Each range the gate accepts gives two numbers: its innovation y (the range minus the one the
estimate predicted before it) and, after the window's update that took it, its residual r. For
a linear Gaussian update of a range of noise R and predicted variance S = H P H^T + R:
E[y^2] = S and E[r^2] = R^2 / S, so R = sqrt(E[y^2] E[r^2]) whatever P is. The smoother's P
for this would be the joint pose-anchor marginal, which it does not keep (its gate's isotropic
S leaves out the correlation and overstates the state's share several times: taking it off
left the floor on sims). Both spreads are measured robustly (rosam.core.range_noise: the MAD,
blind to outliers the gate lets through) over the latest ``range.sigma_window`` ranges.

Samples come from the gate only (anchors.py): an anchor's first gate_after_s in the graph,
the start-up batch and lockout pass-throughs give none. A range that states its sigma gives
y / stated and r / stated to a second pair of spreads: their product is the factor between
the ranges' real noise and their statement (``stated_factor``). Until that is in, the anchor
initialiser's fits say it (``hint_stated``: the robust residual spread of a fit over the
stated sigma; it holds dead reckoning's drift too, so it can only overstate). With
``range.sigma_from_data = "use"`` (the default) new ranges get the estimate; factors already in the window
keep the sigma they were made with, and the whole-log batch restates every range with the
final estimate. (Waiting until an anchor's marginal was below the prior noise kept the early
innovations out on Plaza1, but an anchor's marginal is relative to the gauge: on an 80 m field
it stayed at 1.7 m and no sample was ever taken.)
"""
from __future__ import annotations

import math

import numpy as np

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
        # the same for stated sigmas, as ratios (dimensionless; 1 until the data says otherwise)
        self._prior_n = AdaptiveRangeSigma(1.0, cfg.sigma_window, 0.0, math.inf, enabled=self.on, every=EVERY)
        self._post_n = AdaptiveRangeSigma(1.0, cfg.sigma_window, 0.0, math.inf, enabled=self.on, every=EVERY)
        self._hints: list[float] = []
        self.stated_factor = 1.0  # what a stated sigma is multiplied by

    def hint_stated(self, factor: float) -> None:
        """A fit's robust residual spread over the stated sigma (anchor_init.py): the factor
        until the online estimate is in."""
        if not (self.use and math.isfinite(factor) and factor > 0) or self.stated_ready:
            return
        self._hints.append(factor)
        self.stated_factor = self._clip_factor(float(np.median(self._hints)))
        self._report_stated()

    @property
    def stated_ready(self) -> bool:
        return self._prior_n.estimated and self._post_n.estimated

    def _clip_factor(self, f: float) -> float:
        # the same bounds as the metric estimate, relative: never NaN, never zero
        return min(max(f, 1.0 / self.cfg.stated_factor_max), self.cfg.stated_factor_max)

    def _report_stated(self) -> None:
        self.stats.extra["stated_sigma_factor"] = float(self.stated_factor)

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
        before, before_n = self._post.samples, self._post_n.samples
        newest = len(track) - 1
        for rec, y in pending:
            r = _residual(isam, anchors, rec, track.kf_pose[newest] if rec.k == newest else None)
            if r is None:
                continue
            if rec.stated is not None:
                self._prior_n.add(y / rec.stated)
                self._post_n.add(r / rec.stated)
            else:
                self._prior.add(y)
                self._post.add(r)
        if self.stated_ready and self._post_n.samples // EVERY != before_n // EVERY:
            f = self._clip_factor(math.sqrt(self._prior_n.sigma * self._post_n.sigma))
            if self.use:
                self.stated_factor = f
            self.stats.extra["stated_sigma_factor_estimate"] = f
            self._report_stated()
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
        if not self.use:
            return
        s2 = self.sigma ** 2
        for rec in records:
            if rec.noise is not None and self.ready:
                rec.sigma = math.sqrt(max(rec.sigma ** 2 - rec.noise ** 2, 0.0) + s2)
                rec.noise = self.sigma
            elif rec.stated is not None and rec.placed is not None:  # the final factor's sigma
                now = rec.stated * self.stated_factor
                rec.sigma = math.sqrt(max(rec.sigma ** 2 - rec.placed ** 2, 0.0) + now * now)
                rec.placed = now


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
