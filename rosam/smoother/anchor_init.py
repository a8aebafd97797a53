"""The accumulating anchor initialiser: (robot position, range) pairs per anchor, and a robust
multilateration (``rosam.core.hypotheses``) once the batch can fix the anchor (enough ranges,
a long enough baseline, the mirror image excluded, a tight fit). Its thresholds are
``[rosam.anchor_init]`` (config.AnchorInitConfig). numpy only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rosam.core.hypotheses import assess, find_hypotheses, scale_consider_cov, valley_extent
from rosam.core.multilateration import baseline_m, straightness

from .config import AnchorInitConfig

_FORCE = 1 << 30  # new_since_solve value that forces the next try_initialize to solve
_LOSS = "soft_l1"  # robust loss of every fit


@dataclass
class AnchorInit:
    anchor: str
    xy: np.ndarray                  # (2,) best hypothesis
    cov: np.ndarray                 # (2, 2)
    hypotheses: list[np.ndarray]    # plausible positions, best first (one when resolved)
    ambiguous: bool                 # more than one hypothesis is still plausible
    inlier_fraction: float
    rms_residual_m: float
    n_used: int                     # ranges in the batch that produced this
    # Worst one-sigma of the fit from range noise alone (``cov`` also holds the effect of an
    # uncalibrated scale, see AnchorInitConfig.scale_sigma); this is what is gated.
    fit_sigma_m: float = 0.0
    # The unit of every test: the ranges' noise as the fit found it (robust residual spread,
    # found_sigma_m), and no less than the scale the fit started from.
    noise_sigma_m: float = 0.0
    found_sigma_m: float = 0.0
    stated_sigma_m: float = math.nan  # what the ranges stated (median), nan when nothing


@dataclass
class _Track:
    t: list[float] = field(default_factory=list)
    xy: list[np.ndarray] = field(default_factory=list)
    r: list[float] = field(default_factory=list)
    stated: list[float] = field(default_factory=list)  # the ranges' own sigma (nan: none stated)
    new_since_solve: int = 0
    interval: float = 0.0               # ranges to wait before the next solve (backoff)
    geometry_at_solve: tuple[float, float] = (0.0, 0.0)  # (straightness, baseline) then
    solved_once: bool = False
    latest: AnchorInit | None = None    # last computed result, ambiguous or not
    resolved: AnchorInit | None = None  # first unambiguous result; sticky
    reason: str = ""                    # why it is not fixed yet (the estimate reports it)


class AnchorInitializer:
    """Accumulates (robot position, range) per anchor and multilaterates when the batch can
    fix the anchor. ``robust_scale_m``: the first fit's loss scale for ranges that state no
    sigma (the smoother keeps it at its current range noise); a stated sigma times
    ``stated_factor`` is the first for those that do. Every decision is then made in units of
    the fit's own robust residual spread (never below that first scale), so one set of
    thresholds holds in a 2 m room and on a kilometre field; ``sigma_floor_m`` only keeps that
    unit above zero."""

    def __init__(self, cfg: AnchorInitConfig | None = None, robust_scale_m: float = 0.5,
                 sigma_floor_m: float = 0.03):
        self.cfg = cfg = cfg or AnchorInitConfig()
        self.min_ranges = max(int(cfg.min_ranges), 3)
        self.max_window = max(int(cfg.max_window), self.min_ranges, 8)
        self.robust_scale_m = float(robust_scale_m) if robust_scale_m > 0 else 0.5
        self.stated_factor = 1.0
        self.sigma_floor_m = max(float(sigma_floor_m), 1e-6)
        # Range calibration applied before solving (measured = scale * true + offset); the
        # smoother sets it from its own estimate so later anchors start calibrated.
        self.range_scale, self.range_offset = 1.0, 0.0
        self.rejected = 0      # add() calls with non-finite or negative values (ignored)
        self.solves = 0        # multilaterations run (for cost accounting)
        self._tracks: dict[str, _Track] = {}

    # -- accumulation ---------------------------------------------------------------------
    def add(self, anchor: str, robot_xy: np.ndarray, range_m: float, t: float,
            stated_sigma: float | None = None) -> None:
        try:
            xy = np.asarray(robot_xy, dtype=float).reshape(2)
            r, t = float(range_m), float(t)
        except (TypeError, ValueError):
            self.rejected += 1
            return
        if not (np.all(np.isfinite(xy)) and math.isfinite(r) and r >= 0.0 and math.isfinite(t)):
            self.rejected += 1
            return
        tr = self._tracks.setdefault(anchor, _Track())
        tr.t.append(t)
        tr.xy.append(xy)
        tr.r.append(r)
        tr.stated.append(float(stated_sigma) if stated_sigma else math.nan)
        tr.new_since_solve += 1
        if len(tr.r) > self.max_window:
            half = len(tr.r) // 2
            keep = list(range(0, half, 2)) + list(range(half, len(tr.r)))
            tr.t = [tr.t[k] for k in keep]
            tr.xy = [tr.xy[k] for k in keep]
            tr.r = [tr.r[k] for k in keep]
            tr.stated = [tr.stated[k] for k in keep]

    def transform_positions(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        """Map every stored robot position through ``fn`` ((N, 2) -> (N, 2)), e.g. the
        rotation that fixes the frame's heading after start-up; forces a re-solve."""
        for tr in self._tracks.values():
            if not tr.t:
                continue
            xy = np.asarray(fn(np.asarray(tr.xy, dtype=float).reshape(-1, 2)), dtype=float)
            if xy.shape == (len(tr.t), 2) and np.all(np.isfinite(xy)):
                tr.xy = list(xy)
                tr.new_since_solve = _FORCE

    def set_calibration(self, scale: float = 1.0, offset: float = 0.0) -> None:
        """Ranges are corrected as (range - offset) / scale before solving. Ignored when not
        finite or the scale is not positive. Forces a re-solve of unresolved anchors."""
        try:
            scale, offset = float(scale), float(offset)
        except (TypeError, ValueError):
            return
        if not (math.isfinite(scale) and math.isfinite(offset) and scale > 0):
            return
        self.range_scale, self.range_offset = scale, offset
        for tr in self._tracks.values():
            tr.new_since_solve = _FORCE

    def batch(self, anchor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, robot_xy, ranges) currently held for ``anchor``."""
        tr = self._tracks.get(anchor)
        if tr is None or not tr.r:
            return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
        return np.asarray(tr.t), np.asarray(tr.xy), np.asarray(tr.r)

    # -- solving --------------------------------------------------------------------------
    def try_initialize(self, anchor: str) -> AnchorInit | None:
        """The anchor's initial estimate, or None while the data cannot fix it (too few
        ranges, too little baseline, mirror ambiguity, too uncertain, too many outliers).
        Once resolved the same result is returned again."""
        tr = self._tracks.get(anchor)
        if tr is None:
            return None
        if tr.resolved is not None:
            return tr.resolved
        every = self.cfg.recompute_every
        if not tr.solved_once or tr.new_since_solve >= max(tr.interval, every) \
                or (tr.new_since_solve >= every and self._geometry_changed(tr)):
            tr.latest = self._solve(anchor, tr)
            if tr.latest is not None and not tr.latest.ambiguous and self._good(tr.latest):
                tr.resolved = tr.latest
                return tr.resolved
        res = tr.latest
        if res is None or not self._good(res) or res.ambiguous:
            return None
        return res

    def _geometry_changed(self, tr: _Track) -> bool:
        """The path bent or grew since the last solve: worth solving before the backoff ends."""
        s0, b0 = tr.geometry_at_solve
        s1, b1 = self._geometry(np.asarray(tr.xy))
        return s1 > s0 + 0.05 or b1 > 1.25 * b0

    @staticmethod
    def _geometry(p: np.ndarray) -> tuple[float, float]:
        return straightness(p), baseline_m(p)

    def _good(self, res: AnchorInit) -> bool:
        return not self._why_not_good(res)

    def _why_not_good(self, res: AnchorInit) -> str:
        """Why an unambiguous fit is not trusted yet, or "" when it is."""
        cfg = self.cfg
        limit = cfg.max_sigma_sigmas * res.noise_sigma_m
        if not res.fit_sigma_m <= limit:  # NaN is not trusted either
            return (f"fit too uncertain ({res.fit_sigma_m:.2f} m > anchor_init.max_sigma_sigmas = "
                    f"{cfg.max_sigma_sigmas:g} x the ranges' {res.noise_sigma_m:.2f} m)")
        if not res.inlier_fraction >= cfg.min_inlier_fraction:
            return (f"too few ranges fit ({res.inlier_fraction:.0%} within the robust scale < "
                    f"anchor_init.min_inlier_fraction = {cfg.min_inlier_fraction:.0%})")
        return ""

    def pending(self, entered) -> dict[str, str]:
        """Anchors ranged but not fixed yet, each with the reason."""
        out = {}
        for a, tr in self._tracks.items():
            if a in entered or tr.resolved is not None:
                continue
            out[a] = tr.reason or f"collecting ranges ({len(tr.r)} of {self.min_ranges})"
        return out

    def _noise(self, xy: np.ndarray, p: np.ndarray, r: np.ndarray) -> float:
        """The ranges' noise as a fit at ``xy`` shows it: the robust spread (MAD about the
        median) of its residuals, floored. It holds dead reckoning's drift too: what the fit
        can tell the anchor to is the ranges' noise and the path's error together."""
        res = r - np.hypot(*(p - xy).T)
        spread = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        return max(spread, self.sigma_floor_m) if math.isfinite(spread) else math.inf

    def _statement(self, stated: np.ndarray, found: float, n: int) -> str:
        """Whether the ranges' stated sigma is far from what the fit found (either way), as a
        note for ``pending``; "" when it holds or nothing is stated. The statement is a prior:
        the ranges are weighed by what the data shows (range_noise.hint_stated)."""
        z = self.cfg.stated_sigma_z
        if z <= 0 or not np.isfinite(stated).any():
            return ""
        sigma = float(np.nanmedian(stated))
        se = z / math.sqrt(2.0 * max(n, 1))
        if sigma * (1.0 - se) <= found <= sigma * (1.0 + se):
            return ""
        kind = "optimistic" if found > sigma else "pessimistic"
        return f"stated sigma {sigma:.2f} m is {kind}: the fit's ranges spread {found:.2f} m"

    def _fit(self, p: np.ndarray, r: np.ndarray, scale: float):
        hyps = find_hypotheses(p, r, scale, loss=_LOSS, merge_radius_m=2.0 * scale, seed=0)
        return hyps, assess(hyps, scale, self.cfg.resolve_chi2)

    def _solve(self, anchor: str, tr: _Track) -> AnchorInit | None:
        cfg = self.cfg
        if len(tr.r) < self.min_ranges:
            return None
        p = np.asarray(tr.xy)
        r = np.maximum((np.asarray(tr.r) - self.range_offset) / self.range_scale, 0.0)
        stated = np.asarray(tr.stated)
        known = np.isfinite(stated)
        # the first scale: what the ranges state (times what the data said of statements so
        # far), else the current range noise
        s0 = float(np.median(stated[known])) * self.stated_factor if known.any() else self.robust_scale_m
        base = baseline_m(p)
        if base < cfg.min_baseline_sigmas * s0:  # not worth a solve yet (nor a step of backoff)
            tr.reason = (f"the robot has moved {base:.2f} m while ranging it < anchor_init.min_baseline_sigmas = "
                         f"{cfg.min_baseline_sigmas:g} x the ranges' {s0:.2f} m")
            return None
        self.solves += 1
        tr.solved_once, tr.new_since_solve = True, 0
        tr.geometry_at_solve = self._geometry(p)
        tr.interval = min(max(tr.interval, cfg.recompute_every / 1.5) * 1.5, cfg.max_backoff * cfg.recompute_every)
        # The loss scale, also the unit the hypotheses are told apart in and the valley is
        # measured in: the first scale, or, for ranges that state a sigma, the fit's own spread
        # when that is clearly larger (an optimistic statement: an acoustic modem's). Not for
        # ranges that state nothing: before calibration their spread is mostly the ranger's
        # scale and offset, and a loss that wide led the 7 % long, +0.5 m ranger's fit into a
        # neighbouring basin (anchors 3.6 m off); never below the first (see the unit below).
        scale = s0
        hyps, (plausible, ambiguous) = self._fit(p, r, scale)
        if plausible and known.any():
            found = self._noise(plausible[0].xy, p, r)
            if found > cfg.rescale_ratio * scale:
                scale = found
                hyps, (plausible, ambiguous) = self._fit(p, r, scale)
        if not plausible:
            tr.reason = "no plausible fit yet"
            return None
        best = plausible[0]
        noise = self._noise(best.xy, p, r)
        note = self._statement(stated[known], noise, int(known.sum()))
        # The unit of every test below: the first scale (the statement, or the range noise the
        # smoother knows by now), and for stated ranges their spread when it is larger (the
        # statement was optimistic). Never the spread alone: before the ranger is calibrated its
        # scale and offset errors are model errors the fit absorbs unseen (sim:bias fits were
        # 0.5-0.9 m off claiming 0.03 m at a 0.1 m spread), and for ranges that state nothing
        # the spread is mostly those errors (the 7 % long, +0.5 m ranger entered anchors early
        # at its 0.8 m spread, and its start-up batch fell into a neighbouring basin).
        unit = max(noise, s0) if known.any() else s0
        if base < cfg.min_baseline_sigmas * unit:
            tr.reason = "; ".join(filter(None, (
                f"the robot has moved {base:.2f} m while ranging it < anchor_init.min_baseline_sigmas = "
                f"{cfg.min_baseline_sigmas:g} x the ranges' {unit:.2f} m", note)))
            return None
        tr.reason = "mirror image not excluded yet (the path must bend)" if ambiguous else ""
        if not ambiguous:
            extent = valley_extent(best.xy, p, r, scale, loss=_LOSS)
            if not extent <= cfg.max_extent_sigmas * unit:
                # Not fixed yet: report it as ambiguous (the valley is the alternative).
                ambiguous = True
                tr.reason = (f"the fit's cost valley is {extent:.2f} m long (> anchor_init.max_extent_sigmas = "
                             f"{cfg.max_extent_sigmas:g} x the ranges' {unit:.2f} m): the ranges do not pin it yet")
        out = AnchorInit(anchor=anchor, xy=best.xy.copy(), cov=best.cov.copy(),
                         hypotheses=[h.xy.copy() for h in plausible], ambiguous=ambiguous,
                         inlier_fraction=best.inlier_fraction,
                         rms_residual_m=best.rms_residual_m, n_used=len(r), noise_sigma_m=unit,
                         found_sigma_m=noise,
                         stated_sigma_m=float(np.median(stated[known])) if known.any() else math.nan)
        out.fit_sigma_m = float(math.sqrt(max(np.linalg.eigvalsh(out.cov)[-1], 0.0)))
        if cfg.scale_sigma > 0:
            out.cov = out.cov + scale_consider_cov(out.xy, p, r, cfg.scale_sigma, 3.0 * scale)
        if not ambiguous:
            tr.reason = self._why_not_good(out)
        if note:
            tr.reason = f"{tr.reason}; {note}" if tr.reason else note
        return out
