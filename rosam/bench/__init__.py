"""Evaluation at scale: many sources, seeds and config settings on a process pool or a Dask
cluster, with a resumable cache (``rosam bench``), and noise-parameter search with Optuna on
the same tasks (``rosam tune``).

    from rosam.bench import run_bench
    res = run_bench("quick", ["rosam", "ekf"], scheduler="processes", workers=2, out="results/b")

Modules: ``task`` (one task and what a worker does with it), ``suites`` (suites, seeds, grids
-> tasks), ``pool`` (executors, lost-worker retries), ``cache``, ``run`` (probe, cache, run),
``report`` (bench.csv/.md/.png), ``tune`` (Optuna search over the same tasks).
"""
from __future__ import annotations

from pathlib import Path

from rosam.core.errors import RosamError


def run_bench(suite: str, estimators: list[str] | None = None, config=None, seeds: int | None = None,
              grid: dict[str, list] | None = None, scheduler: str = "processes", workers: int | None = None,
              out: str | Path | None = None, progress: bool = False, time_limit_s: float | None = None,
              task_fn=None):
    """Every task of ``suite`` (a built-in name or a TOML file); rows, and bench.csv, bench.md
    and bench.png in ``out`` (also the cache: a rerun into the same folder runs only what is
    missing)."""
    from rosam.bench.cache import Cache
    from rosam.bench.pool import Pool
    from rosam.bench.report import write_outputs
    from rosam.bench.run import run_tasks
    from rosam.bench.suites import DEFAULT_ESTIMATORS, expand, load_suite
    from rosam.bench.task import run_task
    from rosam.config import Config
    from rosam.results import prepare_out_dir

    s = load_suite(suite)
    names = estimators or s.estimators or DEFAULT_ESTIMATORS
    tasks = expand(s, names, config or Config(), seeds, grid, time_limit_s)
    out_dir = prepare_out_dir(out) if out is not None else None
    cache = Cache(out_dir)
    with Pool(scheduler, workers) as pool:
        res = run_tasks(tasks, pool, cache, progress, task_fn or run_task)
    if out_dir is not None:
        res.out = out_dir
        kept = (f"the cache {cache.path} missed rows too ({cache.error}): a rerun runs them again"
                if cache.error else f"the rows are in {cache.path}: a rerun into {out_dir} writes them "
                "without running the tasks again")
        try:
            res.files = write_outputs(out_dir, res, s.name)
        except OSError as e:  # a disk that filled: one line, naming the file
            raise RosamError(f"cannot write {e.filename or out_dir}: {e.strerror or e}; {kept}") from None
        if cache.error:
            import sys
            print(f"rosam: warning: cannot append to {cache.path} ({cache.error}): a rerun into {out_dir} "
                  "runs the missing tasks again", file=sys.stderr)
    return res
