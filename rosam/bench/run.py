"""Run a list of tasks on a pool: probe each stream, reuse cached rows, run the rest, longest
first, and return one row per task in the order given.

Two rounds on the same executor: first every distinct (spec, source settings) is opened and
its events hashed on a worker (the cache key needs the stream hash, and only a worker may
need to be able to read the source), then the tasks the cache lacks run, the longest first so
two workers finish together rather than one idling while the other runs Plaza1.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rosam.bench.cache import Cache, cache_key
from rosam.bench.pool import Pool, TaskRunner
from rosam.bench.task import Task, code_version, probe_stream, run_task, source_config_hash

# Relative cost per event, to order tasks longest first (dead reckoning is ~20x cheaper).
COST = {"deadreckoning": 0.05}


@dataclass
class BenchResult:
    rows: list[dict]
    scheduler: str
    workers: int
    version: str
    wall_s: float
    cached: int = 0
    ran: int = 0
    retried: int = 0
    out: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["error"]]


def _probe(payload: tuple) -> dict:
    spec, config = payload
    return probe_stream(spec, config)


def _lost(payload, message: str) -> dict:
    if isinstance(payload, Task):
        return {"task": payload, "metrics": None, "run": None, "worker": None, "error": message,
                "wall_time_s": None}
    return {"spec": payload[0], "stream_hash": None, "events": 0, "duration_s": 0.0, "error": message}


def make_row(task: Task, result: dict | None, probe: dict) -> dict:
    """The row of a task from its worker's result (or from the probe, when that failed)."""
    run = (result or {}).get("run") or {}
    return {"source": task.source, "estimator": task.estimator, "seed": task.seed, "setting": task.setting,
            "config_hash": task.config_hash, "stream_hash": run.get("stream_hash", probe.get("stream_hash")),
            "duration_s": run.get("duration_s", probe.get("duration_s")),
            "events": run.get("events", probe.get("events")),
            "metrics": (result or {}).get("metrics"),
            "wall_time_s": (result or {}).get("wall_time_s"), "cpu_time_s": (result or {}).get("cpu_time_s"),
            "worker": (result or {}).get("worker"),
            "error": (result or {}).get("error") if result else probe.get("error")}


def probe_all(runner: TaskRunner, tasks: list[Task]) -> dict[tuple, dict]:
    seen = set()
    for t in tasks:
        key = (t.spec, source_config_hash(t.config))
        if key not in seen:
            seen.add(key)
            runner.submit(_probe, (t.spec, t.config), tag=key)
    return dict(runner.completed())


def _progress_bar(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs, pipes).
    return tqdm(total=total, initial=initial, unit="task", disable=None if enabled else True,
                dynamic_ncols=True, leave=False)


def run_tasks(tasks: list[Task], pool: Pool, cache: Cache | None = None, progress: bool = False,
              task_fn: Callable = run_task, version: str | None = None,
              on_row: Callable[[dict, int, int], None] | None = None) -> BenchResult:
    """Every task once (the cache's rows reused); ``on_row(row, done, total)`` after each task
    that ran, for callers that say what they do where a progress bar cannot show (a test run)."""
    t0 = time.perf_counter()
    version = version or code_version()
    cache = cache or Cache(None)
    runner = TaskRunner(pool, on_lost=_lost)
    probes = probe_all(runner, tasks)
    rows: dict[int, dict] = {}
    todo: list[tuple[int, str, Task, dict]] = []
    cached = 0
    for i, t in enumerate(tasks):
        probe = probes[(t.spec, source_config_hash(t.config))]
        if probe["error"]:
            rows[i] = make_row(t, None, probe)
            continue
        key = cache_key(probe["stream_hash"], t.estimator, t.config_hash, version)
        hit = cache.get(key)
        if hit is not None:
            rows[i] = {**hit, "source": t.source, "seed": t.seed, "setting": t.setting}
            cached += 1
        else:
            todo.append((i, key, t, probe))
    todo.sort(key=lambda x: -x[3]["events"] * COST.get(x[2].estimator, 1.0))
    for i, key, t, probe in todo:
        runner.submit(task_fn, t, tag=(i, key, probe))
    bar = _progress_bar(len(tasks), len(rows), progress)
    try:
        for (i, key, probe), result in runner.completed():
            rows[i] = make_row(tasks[i], result, probe)
            cache.put(key, rows[i])
            bar.update(1)
            if on_row is not None:
                on_row(rows[i], len(rows), len(tasks))
    finally:
        bar.close()
    return BenchResult([rows[i] for i in range(len(tasks))], pool.scheduler, pool.workers, version,
                       time.perf_counter() - t0, cached=cached, ran=len(todo), retried=runner.retried)
