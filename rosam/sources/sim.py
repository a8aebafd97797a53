"""The seeded simulator: ``sim``, ``sim:NAME``, ``sim:NAME?key=value&...``.

A differential-drive robot laps a closed path among fixed anchors; it reports wheel
odometry (distance and heading change per step) and round-robin ranges to every anchor. With
``lateral_slip`` or ``holonomic`` the body also moves sideways and odometry is the full SE(2)
increment (dx, dy, dtheta) between consecutive true poses, plus noise.
Settings are ``SimConfig`` fields: the ``[sim]`` config section, overridden by the named
scenario, overridden by the ``?key=value`` options.

Events are generated lazily, one time chunk at a time with vectorised numpy, so a run of
hours streams in flat memory; each iteration re-seeds the generators, so a Source replays
the very same events, bit for bit, for the same settings. Each kind of randomness has its
own generator stream, so e.g. turning NLOS outliers on leaves the Gaussian range noise
unchanged: scenarios differ only by what they change.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterator

import numpy as np

from rosam.core.events import Event, OdometryEvent, RangeEvent
from rosam.core.source import GroundTruth, KnownAnchor, Source, SourceMeta
from rosam.core.trajectory import Trajectory, wrap_angle

from .sim_config import SimConfig, apply_options, settings_for, validate  # noqa: F401 (re-exported)
from .sim_paths import LoopPath, build_path, control_polygon, place_polygon
from .sim_scenarios import SCENARIOS, list_scenarios  # noqa: F401 (re-exported)

CHUNK_S = 60.0  # simulated seconds generated per numpy batch, at most
CHUNK_EVENTS = 100_000  # ... and about this many events per batch (many anchors, high rates)

# ---------------------------------------------------------------- world


def robot_entropy(seed: int, robot: int):
    """The entropy of robot ``robot``'s randomness among several: robot 0 draws what a one-robot
    run of the seed draws; each other robot its own streams, independent of how many there are."""
    return seed if robot == 0 else [seed, 0x726F626F, robot]  # 'robo'


def _streams(seed) -> dict[str, np.random.Generator]:
    """One independent generator per kind of randomness (numpy SeedSequence spawning)."""
    kinds = ("layout", "path", "known", "odometry", "ranges", "bursts", "tails")  # append only: a
    # child's draws depend on its index alone, so a new kind leaves every older stream as it was
    children = np.random.SeedSequence(seed).spawn(len(kinds))
    return {k: np.random.default_rng(c) for k, c in zip(kinds, children)}


def field_y(cfg: SimConfig) -> float:
    """The field's extent along y: ``field_size_y``, or ``field_size`` (a square field)."""
    return cfg.field_size_y if cfg.field_size_y > 0 else cfg.field_size


def anchor_layout(cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    n, f, fy = cfg.n_anchors, cfg.field_size, field_y(cfg)
    if cfg.layout == "grid":
        side = math.ceil(math.sqrt(n))
        g = np.linspace(0.0, f, side) if side > 1 else np.array([f / 2.0])
        gy = np.linspace(0.0, fy, side) if side > 1 else np.array([fy / 2.0])
        gx, gy = np.meshgrid(g, gy)
        return np.column_stack([gx.ravel(), gy.ravel()])[:n]
    if cfg.layout == "random":
        return rng.uniform(0.0, f if fy == f else np.array([f, fy]), size=(n, 2))
    # square: evenly spaced along the field's edge, starting at a corner (4 -> the corners)
    p = np.arange(n) * 4.0 / n
    side, frac = np.floor(p).astype(int), p - np.floor(p)
    corners = np.array([[0, 0], [f, 0], [f, fy], [0, fy], [0, 0]], dtype=float)
    pts = corners[side] + frac[:, None] * (corners[side + 1] - corners[side])
    if n == 4:  # the seed's order: (0,0) (5,0) (0,5) (5,5)
        pts = pts[[0, 1, 3, 2]]
    return pts


class SimSource(Source):
    """One simulated robot. ``robot`` (sim_multi): its index among several, whose anchors and
    anchor knowledge it shares with robot 0 while its path and noise are its own, and ``tag`` the
    id its events name (None: a one-robot stream)."""

    def __init__(self, name: str, cfg: SimConfig, options: dict[str, str], robot: int = 0, tag: str | None = None):
        self.cfg, self.tag = cfg, tag
        self._entropy = robot_entropy(cfg.seed, robot)
        world, rngs = _streams(cfg.seed), _streams(self._entropy)
        self.anchors = anchor_layout(cfg, world["layout"])
        self.anchor_ids = [str(i) for i in range(cfg.n_anchors)]
        poly = control_polygon(cfg.trajectory, cfg.field_size, cfg.margin, cfg.lanes, cfg.waypoints,
                               rngs["path"], field_y(cfg))
        self.path = self._timed_path(place_polygon(poly, robot, cfg.field_size, field_y(cfg)), cfg)
        n_odom = int(math.floor(cfg.duration_s * cfg.odom_rate + 1e-9)) + 1
        self._odom_t = np.arange(n_odom) / cfg.odom_rate
        poses = self._body_poses(self._odom_t)
        poses[:, 2] = wrap_angle(poses[:, 2])
        self.truth = truth = Trajectory(self._odom_t, poses)
        spec = f"sim:{name}" + ("?" + "&".join(f"{k}={v}" for k, v in sorted(options.items())) if options else "")
        meta = SourceMeta(
            name=spec,
            finite=True,
            start_pose=self._stated_start(cfg, truth.poses[0]) if cfg.start_pose_known else None,
            known_anchors=self._known(cfg, world["known"]),
            ground_truth=GroundTruth(
                trajectory=truth,
                anchors={i: (float(x), float(y)) for i, (x, y) in zip(self.anchor_ids, self.anchors)},
            ),
            description=SCENARIOS[name][0],
            extra={"scenario": name, "settings": dataclasses.asdict(cfg),
                   "path_length_m": self.path.length, "laps": cfg.duration_s / self.path.lap_time},
        )
        super().__init__(meta)

    @property
    def _lateral(self) -> bool:
        """Whether the body moves sideways; off, the streams are the differential drive's, bit for bit."""
        return self.cfg.holonomic or self.cfg.lateral_slip != 0.0

    def _body_poses(self, t: np.ndarray) -> np.ndarray:
        """True poses at ``t``: the path's position with the body's heading (unwrapped)."""
        poses = self.path.poses_at(t)
        if self.cfg.holonomic:
            poses[:, 2] = self.path.heading[0]
        elif self.cfg.lateral_slip:
            # body velocity v (cos b, sin b) with tan b = slip moves along the path: heading = tangent - b
            poses[:, 2] -= math.atan(self.cfg.lateral_slip)
        return poses

    @staticmethod
    def _timed_path(poly: np.ndarray, cfg: SimConfig) -> LoopPath:
        path = build_path(poly, cfg.speed, cfg.max_turn_rate)
        # Whole laps: the nearest lap count that needs at most 25 % more speed (and turn
        # rate) than asked; a run shorter than 0.8 lap is left unfinished rather than rushed.
        ratio = cfg.duration_s / path.lap_time
        laps = max(1, round(ratio))
        while laps >= 1 and ratio / laps < 0.8:
            laps -= 1
        if cfg.whole_laps and laps >= 1:
            path.lap_t = path.lap_t * (cfg.duration_s / (laps * path.lap_time))
        return path

    @staticmethod
    def _stated_start(cfg, pose) -> tuple[float, float, float]:
        x, y, th = (float(v) for v in pose)
        return (x + cfg.start_shift_error, y, float(wrap_angle(th + cfg.start_heading_error)))

    def _known(self, cfg: SimConfig, rng: np.random.Generator) -> list[KnownAnchor]:
        if not cfg.known_anchors:
            return []
        noisy = self.anchors + rng.normal(0.0, cfg.known_sigma, size=self.anchors.shape)
        return [KnownAnchor(i, float(x), float(y), cfg.known_sigma) for i, (x, y) in zip(self.anchor_ids, noisy)]

    # ------------------------------------------------------------ events

    def __iter__(self) -> Iterator[Event]:
        return self._generate()

    def _generate(self) -> Iterator[Event]:
        cfg = self.cfg
        rngs = _streams(self._entropy)  # fresh every iteration: replay is exact
        hold = 4.0 * cfg.time_jitter_s  # a later chunk can put a stamp this far back
        blocked_until = np.full(cfg.n_anchors, -np.inf)
        carry = _Batch.empty()
        chunk = min(CHUNK_S, max(1.0, CHUNK_EVENTS / (cfg.range_rate * cfg.n_anchors + cfg.odom_rate)))
        n_chunks = max(1, math.ceil(cfg.duration_s / chunk))
        for c in range(n_chunks):
            t0, last = c * chunk, c == n_chunks - 1
            t1 = cfg.duration_s if last else (c + 1) * chunk
            parts = [carry, self._ranges(t0, t1, last, rngs, blocked_until)]
            if cfg.odometry:
                parts.append(self._odometry(t0, t1, last, rngs["odometry"]))
            batch = _Batch.concat(parts).sorted()
            ready, carry = (batch, _Batch.empty()) if last else batch.split(t1 - hold)
            yield from ready.events(self.anchor_ids, self._lateral, cfg.stated_sigma or None,
                                    cfg.odom_states_cov, self.tag)

    def _odometry(self, t0: float, t1: float, last: bool, rng: np.random.Generator) -> "_Batch":
        cfg = self.cfg
        k = _slots(t0, t1, last, cfg.odom_rate, 0.0, len(self._odom_t))
        t = self._odom_t[k]
        if self._lateral:
            return self._odometry_se2(k, t, rng)
        prev = self.path.poses_at(self._odom_t[np.maximum(k - 1, 0)])
        cur = self.path.poses_at(t)
        # chord length and heading change: exact for an arc under midpoint integration
        d = np.hypot(cur[:, 0] - prev[:, 0], cur[:, 1] - prev[:, 1])
        dh = cur[:, 2] - prev[:, 2]
        nd, nh = rng.standard_normal(len(k)), rng.standard_normal(len(k))
        sd = cfg.odom_dist_noise * d + cfg.odom_dist_floor
        sh = cfg.odom_heading_noise * np.abs(dh) + cfg.odom_heading_per_m * d + cfg.odom_heading_floor
        dist = cfg.odom_scale * d + sd * nd
        dhead = cfg.odom_heading_scale * dh + sh * nh
        first = k == 0  # the first reading only says where motion starts: exactly zero
        dist[first], dhead[first] = 0.0, 0.0
        return _Batch(t, np.zeros(len(k), dtype=np.int64), np.full(len(k), -1, dtype=np.int64), dist, dhead,
                      sd=sd, sh=sh)

    def _odometry_se2(self, k: np.ndarray, t: np.ndarray, rng: np.random.Generator) -> "_Batch":
        """Body-frame increments between consecutive true poses (exact SE(2) between), noisy:
        the distance noise on dx and on dy, the heading noise as for the differential drive. The
        lateral draw comes after the two the differential drive makes, from the same stream."""
        cfg = self.cfg
        prev, cur = self._body_poses(self._odom_t[np.maximum(k - 1, 0)]), self._body_poses(t)
        c, s = np.cos(prev[:, 2]), np.sin(prev[:, 2])
        wx, wy = cur[:, 0] - prev[:, 0], cur[:, 1] - prev[:, 1]
        bx, by, dh = c * wx + s * wy, -s * wx + c * wy, cur[:, 2] - prev[:, 2]
        d = np.hypot(bx, by)
        nd, nh, nl = (rng.standard_normal(len(k)) for _ in range(3))
        sd = cfg.odom_dist_noise * d + cfg.odom_dist_floor
        sh = cfg.odom_heading_noise * np.abs(dh) + cfg.odom_heading_per_m * d + cfg.odom_heading_floor
        dx, dy = cfg.odom_scale * bx + sd * nd, cfg.odom_scale * by + sd * nl
        dhead = cfg.odom_heading_scale * dh + sh * nh
        first = k == 0
        dx[first], dy[first], dhead[first] = 0.0, 0.0, 0.0
        return _Batch(t, np.zeros(len(k), dtype=np.int64), np.full(len(k), -1, dtype=np.int64), dx, dhead, dy,
                      sd=sd, sh=sh)

    def _ranges(self, t0: float, t1: float, last: bool, rngs, blocked_until: np.ndarray) -> "_Batch":
        cfg = self.cfg
        n = cfg.n_anchors
        total_rate = cfg.range_rate * n  # slot m goes to anchor m % n at (m + 0.5) / total_rate
        n_slots = int(math.floor(cfg.duration_s * total_rate - 0.5 + 1e-9)) + 1
        m = _slots(t0, t1, last, total_rate, 0.5, n_slots)
        t = (m + 0.5) / total_rate
        j = m % n
        rng = rngs["ranges"]
        noise = rng.standard_normal(len(m))
        if cfg.range_tail_dof > 0:  # its own stream: the Gaussian draws after it stay as they were
            noise = rngs["tails"].standard_t(cfg.range_tail_dof, len(m))
        u_nlos, nlos_bias = rng.random(len(m)), rng.uniform(cfg.nlos_min, cfg.nlos_max, len(m))
        u_drop = rng.random(len(m))
        jitter = np.clip(rng.standard_normal(len(m)), -4.0, 4.0) * cfg.time_jitter_s
        true = np.hypot(*(self.path.positions_at(t) - self.anchors[j]).T)
        r = cfg.range_scale * true + cfg.range_offset + cfg.range_sigma * noise
        # Noise can take a range near an anchor below zero; it is emitted as a device would
        # report it, and the stream guard drops and counts it as it does a logged one.
        r = r + np.where(u_nlos < cfg.nlos_rate, nlos_bias, 0.0)
        keep = u_drop >= cfg.dropout
        if cfg.max_range > 0:
            keep &= true <= cfg.max_range
        if cfg.burst_rate > 0:
            keep &= ~_in_burst(t, j, t0, t1, cfg, rngs["bursts"], blocked_until)
        stamp = np.maximum(t + jitter, 0.0)
        return _Batch(stamp[keep], np.ones(keep.sum(), dtype=np.int64), j[keep], r[keep], np.zeros(keep.sum()))


def _slots(t0: float, t1: float, last: bool, rate: float, offset: float, count: int) -> np.ndarray:
    """Indices i of the regular stamps (i + offset) / rate that fall in [t0, t1) (or [t0, end]
    for the last chunk), from integer arithmetic so no stamp is lost or doubled at a seam."""
    lo = max(0, math.ceil(t0 * rate - offset - 1e-9))
    hi = count if last else min(count, math.ceil(t1 * rate - offset - 1e-9))
    return np.arange(lo, max(lo, hi), dtype=np.int64)


def _in_burst(t, j, t0, t1, cfg: SimConfig, rng: np.random.Generator, blocked_until: np.ndarray):
    """Outages of one anchor at a time: starts are a Poisson process per anchor, lengths
    exponential. ``blocked_until`` carries outages across chunk seams."""
    out = t < blocked_until[j]
    for a in range(cfg.n_anchors):
        count = rng.poisson(cfg.burst_rate * (t1 - t0))
        starts = np.sort(rng.uniform(t0, t1, count))
        ends = np.maximum.accumulate(starts + rng.exponential(cfg.burst_s, count)) if count else starts
        sel = j == a
        if count:
            idx = np.searchsorted(starts, t[sel], side="right") - 1
            hit = (idx >= 0) & (t[sel] < ends[np.maximum(idx, 0)])
            out[sel] |= hit
            blocked_until[a] = max(blocked_until[a], ends[-1])
    return out


class _Batch:
    """Events of one chunk as columns: stamp, kind (0 odometry first at a tie, 1 range),
    anchor index, and values (distance or dx, dheading, dy) or (range, unused, unused), and
    for odometry the sigmas its distance and heading noise were drawn with (sd, sh)."""

    FIELDS = ("t", "kind", "anchor", "a", "b", "c", "sd", "sh")

    def __init__(self, t, kind, anchor, a, b, c=None, sd=None, sh=None):
        self.t, self.kind, self.anchor, self.a, self.b = t, kind, anchor, a, b
        zeros = np.zeros(len(t))
        self.c = zeros if c is None else c
        self.sd = zeros if sd is None else sd
        self.sh = zeros if sh is None else sh

    @classmethod
    def empty(cls) -> "_Batch":
        z = np.zeros(0)
        zi = np.zeros(0, dtype=np.int64)
        return cls(z, zi, zi, z, z, z, z, z)

    @classmethod
    def concat(cls, parts: list["_Batch"]) -> "_Batch":
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.FIELDS))

    def _take(self, idx) -> "_Batch":
        return _Batch(*(getattr(self, f)[idx] for f in self.FIELDS))

    def sorted(self) -> "_Batch":
        return self._take(np.lexsort((self.anchor, self.kind, self.t)))

    def split(self, before: float) -> tuple["_Batch", "_Batch"]:
        cut = int(np.searchsorted(self.t, before, side="left"))
        return self._take(slice(0, cut)), self._take(slice(cut, None))

    def events(self, ids: list[str], lateral: bool = False, stated_sigma: float | None = None,
               states_cov: bool = False, robot: str | None = None) -> Iterator[Event]:
        for t, kind, j, a, b, c, sd, sh in zip(*(getattr(self, f).tolist() for f in self.FIELDS)):
            if kind:
                yield RangeEvent(t, ids[j], a, stated_sigma, robot)
                continue
            # a differential drive's is a unicycle step; a sliding body's the full increment
            ev = OdometryEvent(t, a, c, b, robot=robot) if lateral else OdometryEvent.unicycle(t, a, b, robot)
            yield dataclasses.replace(ev, cov=_odometry_cov(a, b, sd, sh, lateral)) if states_cov else ev


def _odometry_cov(a: float, b: float, sd: float, sh: float, lateral: bool) -> tuple:
    """The covariance the increment's noise was drawn with, in (dx, dy, dtheta): independent
    dx, dy and heading draws for a sliding body; for a unicycle step (distance a, heading
    change b, noises sd, sh) the map (d, dh) -> (d cos(dh/2), d sin(dh/2), dh) applied to
    diag(sd^2, sh^2), plus sd^2 / 100 across the path, since that map leaves it singular."""
    if lateral:
        cov = np.diag([sd * sd, sd * sd, sh * sh])
    else:
        m = 0.5 * b
        jac = np.array([[math.cos(m), -0.5 * a * math.sin(m)], [math.sin(m), 0.5 * a * math.cos(m)], [0.0, 1.0]])
        cov = jac @ np.diag([sd * sd, sh * sh]) @ jac.T
        cov[1, 1] += 0.01 * sd * sd
    return tuple(tuple(float(v) for v in row) for row in cov)


def open_sim(arg: str | None, options: dict[str, str], config) -> Source:
    base = getattr(config, "sim", None) or SimConfig()
    robot = options.get("robot")  # not a setting: which robot of several to keep (sim_multi)
    name, cfg = settings_for(arg, {k: v for k, v in options.items() if k != "robot"}, base)
    if cfg.n_robots > 1 or robot is not None:
        from .sim_multi import open_multi
        return open_multi(name, cfg, options, robot)
    return SimSource(name, cfg, options)
