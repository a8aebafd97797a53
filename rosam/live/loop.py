"""The live loop: ports -> (record, parse) -> queue -> estimators -> JSON poses on stdout.

Reader threads hand raw chunks to ``Ingest``, which under one lock stamps them (one clock),
appends them to the recording, then parses them; so the recording's order is the events'
order, and a replay (rosam.replay.replay_batches) meets the same batches. The main thread takes the
batches off the queue and hands them to every estimator, each on a thread of its own
(rosam.live.bank.LaneBank: a slow start-up batch of one holds up neither the readers nor the
other), which prints one JSON pose per batch, flushed per line:

    {"estimator": "ekf", "t": 8123.45, "x": 1.2, "y": 3.4, "theta": 0.1, "cov": [[...3x3...]]}

``cov`` is null when the estimator gives none. Each estimator's lines come in the order of
its batches; lines of different estimators interleave as their speeds make them. Estimators
are built when the first range arrives, with the anchors known by then (anchors file +
positions the device announced); odometry that came before it is held and then fed in
order, as a replay would feed it.
"""
from __future__ import annotations

import importlib
import math
import queue
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rosam.core.errors import RosamError
from rosam.core.events import Event
from rosam.core.source import KnownAnchor, Problems
from rosam.estimators import ESTIMATORS
from rosam.live.bank import EstimatorBank, LaneBank, LatencyRing, pose_record, write_tum_somewhere  # noqa: F401 - re-exported
from rosam.live.clock import now
from rosam.live.decoder import StreamDecoder
from rosam.live.formats import AUTO, make_parser


@dataclass
class Batch:
    t: float  # arrival stamp of the chunk these events came from
    events: list[Event]


@dataclass
class LiveOptions:
    port: str
    device_format: str
    estimators: list[str]
    baud: int | None = None
    anchors: list[KnownAnchor] = field(default_factory=list)
    odom_port: str | None = None  # a serial path, or udp:PORT
    record: str | None = None
    viewer: str = "none"
    viewer_host: str = "127.0.0.1"  # where the web viewer listens; anything else is warned about
    gt: str | None = None  # ground truth (TUM, live clock) shown by the viewer, never given to an estimator
    init: bool = False
    duration_s: float | None = None
    tum_dir: str | None = None
    bag_out: str | None = None  # --bag-out FILE.mcap|.db3: the run as a ROS 2 bag
    start_pose: tuple[float, float, float] | None = None  # where the robot starts, if known


def by_stamp(events: list[Event]) -> list[Batch]:
    """Events in batches of one stamp. A chunk can complete events stamped earlier (bytes held
    while the format was found, ranges held for a tag height); a replay batches by stamp, so
    the live loop does too, and both print the same poses."""
    batches: list[Batch] = []
    for ev in events:
        if batches and batches[-1].t == ev.t:
            batches[-1].events.append(ev)
        else:
            batches.append(Batch(ev.t, [ev]))
    return batches


class Ingest:
    """The sink of the reader threads (see serial_reader.Sink).

    A port that sends only garbage must not fill the disk: after ``max_garbage_bytes`` in a
    row from one port with no event decoded, its chunks are no longer recorded (one marker
    says so) until a chunk decodes to events again; that chunk is recorded, after parsing.
    A replay then misses at most the garbage and the head of the first good line."""

    def __init__(self, decoder: StreamDecoder, recorder, q: queue.Queue, log, max_garbage_bytes: int = 1_000_000):
        self.decoder, self.recorder, self.q, self.log = decoder, recorder, q, log
        self.lock = threading.Lock()
        self.chunks = 0
        self.gaps: list[float] = []
        self.max_garbage_bytes = max_garbage_bytes
        self.garbage_run: dict[str, int] = {}  # port -> bytes since its last decoded event
        self.unrecorded_bytes = 0

    def chunk(self, port: str, data: bytes, t: float | None = None) -> None:
        with self.lock:
            t = now() if t is None else t  # the stamp taken on arrival, when the bytes were held
            run = self.garbage_run.get(port, 0)
            paused = self.recorder is not None and run > self.max_garbage_bytes
            if self.recorder is not None and not paused:
                self.recorder.chunk(t, port, data)  # before parsing: a crash loses nothing
            self.chunks += 1
            events = self.decoder.decode(t, port, data)
            # garbage is what parses to nothing: another tag's ranges or held odometry are not
            decoded = bool(events) or self.decoder.parsed > 0
            self.garbage_run[port] = 0 if decoded else run + len(data)
            if paused and decoded:
                self.recorder.chunk(t, port, data)
                self.log(f"{port}: events again; recording resumed")
            elif paused:
                self.unrecorded_bytes += len(data)
            elif self.recorder is not None and not decoded and self.garbage_run[port] > self.max_garbage_bytes:
                self.recorder.marker(t, port, "garbage_not_recorded")
                self.log(f"{port}: {self.garbage_run[port]} bytes without one event (wrong --format?); "
                         "no longer recorded until events come")
            for batch in by_stamp(events):
                self.q.put(batch)

    def finish(self) -> None:
        """The ports are closed: what the parsers still hold goes on, as a replay's end does."""
        with self.lock:
            for batch in by_stamp(self.decoder.finish()):
                self.q.put(batch)

    def lost(self, port: str, why: str) -> None:
        with self.lock:
            if self.recorder is not None:
                self.recorder.marker(now(), port, "lost")
        self.log(f"{port} port lost ({why}); reopening, estimators keep their state")

    def reopened(self, port: str, gap_s: float) -> None:
        with self.lock:
            if self.recorder is not None:
                self.recorder.marker(now(), port, "reopened")
            self.decoder.reopened(port)
            self.gaps.append(gap_s)
        self.log(f"{port} port back after a gap of {gap_s:.2f} s")


def check_estimators(names: list[str]) -> None:
    """Fail at start, not at the first range, when an estimator cannot be imported."""
    for n in names:
        module, cls, _, _ = ESTIMATORS[n]
        try:
            getattr(importlib.import_module(module), cls)
        except (ImportError, AttributeError) as e:
            raise RosamError(f"estimator '{n}' is not available: {e}") from None


def percentile_ms(values, q) -> float:
    values = values.values() if isinstance(values, LatencyRing) else np.asarray(values)
    return float(np.percentile(values * 1e3, q)) if len(values) else math.nan


def run_live(opts: LiveOptions, config, stop: threading.Event | None = None, out=sys.stdout, err=sys.stderr,
             ports=None):
    """Run until ``stop`` is set (SIGINT/SIGTERM in the command) or ``duration_s`` passes.
    ``ports`` (rosam.live.ports.Ports) are the ports the command opened before its heavy
    imports; what they read meanwhile is estimated and recorded with its arrival stamps."""
    from rosam.live.ports import Ports
    from rosam.live.recording import RecordingWriter
    from rosam.live.viewer import make_viewer

    live = config.live
    log = lambda msg: print(f"rosam live: {msg}", file=err, flush=True)  # noqa: E731
    try:
        check_estimators(opts.estimators)
        check_options(opts)  # before anything is read: a mistake fails now, not at shutdown
    except BaseException:
        if ports is not None:
            ports.close()
        raise
    if ports is None:
        ports = Ports(opts.port, opts.odom_port, opts.baud or live.baud, live, opts.init, stop, log)
    stop = ports.stop
    problems = Problems()
    decoder = StreamDecoder(opts.device_format, live, opts.anchors, problems, notice=log, announce_tags=True)
    recorder = None
    try:
        if opts.record:
            binary = None if opts.device_format == AUTO else make_parser(opts.device_format).binary
            recorder = RecordingWriter(opts.record, opts.device_format, binary, live, opts.port,
                                       opts.odom_port, opts.anchors, opts.start_pose, notice=log)
        viewer = make_viewer(opts.viewer, live, opts.estimators, opts.viewer_host, opts.gt, err)
        bag = None
        if opts.bag_out:
            from rosam.bagout.writer import BagOut
            bag = BagOut(opts.bag_out)
    except BaseException:
        ports.close()
        raise
    q: queue.Queue = queue.Queue()
    ingest = Ingest(decoder, recorder, q, log, live.max_garbage_record_bytes)
    bank = LaneBank(opts.estimators, config, problems, out, viewer, opts.start_pose, bag)
    early = ports.sink.attach(ingest)
    log(f"reading {opts.port} ({opts.device_format}) into {', '.join(opts.estimators)}"
        + (f"; {early} chunk(s) read while starting up" if early else ""))
    t_end = None if opts.duration_s is None else now() + opts.duration_s
    try:
        _consume(q, bank, decoder, stop, t_end)
    finally:
        ports.close()
        ingest.finish()
        _drain(q, bank, decoder, log, "no recording keeps them" if recorder is None else
               "the recording had stopped before them" if recorder.failed else "they are in the recording")
        if recorder is not None:
            recorder.close()
            if recorder.failed:
                bank.failures.append(f"recording ({recorder.failed})")
        tum_base = _tum_base(opts)
        written = bank.finish(tum_base, log)
        viewer.close()
        _summary(log, ingest, problems, bank, written, decoder)
    return bank


def _consume(q, bank: EstimatorBank, decoder: StreamDecoder, stop, t_end) -> None:
    held: list[Batch] = []  # odometry before the first range waits for the estimators
    while not stop.is_set():
        if t_end is not None and now() >= t_end:
            return
        try:
            batch = q.get(timeout=0.05)
        except queue.Empty:
            continue
        if bank.estimators is None:
            if decoder.anchors_at_start is None:
                held.append(batch)
                continue
            _start(bank, decoder)
            for b in held:
                bank.feed(b)
            held.clear()  # fed: not kept for the rest of the run
        bank.feed(batch)


def _start(bank: EstimatorBank, decoder: StreamDecoder) -> None:
    """The estimators, at the first range: its tag is known by then (the lead, whose the start
    pose and the odometry are); tags named up front (``live.tags``) go to the joint form."""
    bank.start(decoder.anchors_at_start, decoder.tags.lead, decoder.tags.up_front)


def _drain(q, bank: EstimatorBank, decoder: StreamDecoder, log, where: str, budget_s: float = 0.8) -> None:
    """What arrived before the stop is still estimated (so the poses match a replay of the
    recording), within a time budget that keeps the stop prompt: handed to the estimators,
    then each given what is left of the budget to finish (``bank.settle``)."""
    end, left = now() + budget_s, 0
    while True:
        try:
            batch = q.get_nowait()
        except queue.Empty:
            break
        if now() > end or bank.estimators is None and decoder.anchors_at_start is None:
            left += 1
            continue
        if bank.estimators is None:
            _start(bank, decoder)
        bank.feed(batch)
    if left:
        log(f"stopped with {left} received batch(es) not estimated ({where})")
    bank.settle(max(0.0, end - now()), log)


def check_options(opts: LiveOptions) -> None:
    """Everything that can be checked before the port opens (rosam.live.ports.check_start)."""
    from rosam.live.ports import check_start

    check_start(opts.odom_port, opts.start_pose, opts.anchors, opts.duration_s, opts.baud,
                opts.tum_dir, opts.record)


def _tum_base(opts: LiveOptions) -> Path:
    if opts.tum_dir:
        return Path(opts.tum_dir) / "rosam-live"
    if opts.record:
        p = Path(opts.record)
        return p.parent / p.stem
    return Path("rosam-live")


def _summary(log, ingest: Ingest, problems: Problems, bank: EstimatorBank, written, decoder) -> None:
    log(f"{ingest.chunks} chunks read, {len(ingest.gaps)} reopen(s)"
        + (f" (gaps {', '.join(f'{g:.2f} s' for g in ingest.gaps)})" if ingest.gaps else ""))
    if decoder.silence.ranges == 0:
        log(f"no range at all was read as {decoder.format_name()}"
            + (f"; the stream began {decoder.silence.sample!r}" if decoder.silence.sample else "; nothing arrived"))
    _tag_summary(log, decoder.tags, bank)
    if ingest.unrecorded_bytes:
        log(f"{ingest.unrecorded_bytes} bytes of garbage not recorded (live.max_garbage_record_bytes)")
    if problems:
        log(f"skipped input: {problems.summary()}")
    for name, lat in bank.latencies.items():
        if lat:
            log(f"{name}: {bank.n_poses[name]} poses, arrival-to-stdout latency median {percentile_ms(lat, 50):.2f} ms, "
                f"p99 {percentile_ms(lat, 99):.2f} ms")
    for name, path in written.items():
        log(f"bag written to {path}" if name == "bag" else f"{name}: trajectory written to {path}")


def _tag_summary(log, tags, bank: EstimatorBank) -> None:
    if len(tags.seen) > 1 or tags.wanted:
        log(f"tags: {', '.join(tags.seen) or 'none'}"
            + (f"; followed {', '.join(tags.wanted)}" if tags.wanted else "; each estimated from its first range")
            + (f"; the odometry was tag {tags.lead}'s" if tags.lead is not None and bank.saw_odometry else ""))
    if tags.others:
        log("left out the ranges of " + ", ".join(f"tag {k} ({n})" for k, n in sorted(tags.others.items())))
    if tags.silences:
        log("went silent (no range for live.tag_silent_s): "
            + ", ".join(f"tag {k} ({n} time(s))" for k, n in sorted(tags.silences.items())))
    for name, est in (bank.estimators or {}).items():
        dropped = getattr(est, "robot_ranges_dropped", 0)
        if dropped:
            log(f"{name}: {dropped} tag-to-tag distance(s) not used (one copy per tag has no use for them)")
