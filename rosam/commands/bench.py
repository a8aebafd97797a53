"""`rosam bench [SUITE]`: a suite of sources x seeds x estimators x config grid on a process
pool or a Dask cluster; bench.csv, bench.md, bench.png; resumable."""
from __future__ import annotations

from pathlib import Path


def add_scheduler_options(p) -> None:
    """Options shared by `bench` and `tune`."""
    p.add_argument("--scheduler", default="processes", metavar="WHERE",
                   help="processes (a local process pool, default), dask (a local Dask cluster) "
                        "or tcp://HOST:PORT / tls://HOST:PORT (an existing Dask scheduler; tls:// with "
                        "distributed's security settings off this machine)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="workers of the local pool or cluster (default: one per core)")
    p.add_argument("--seeds", type=int, metavar="N", help="run each sim over seeds 0..N-1")
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "bench", help="benchmark estimators over a suite of sources, seeds and settings, in parallel",
        description="Run every (source, seed, estimator, setting) of a suite as one task on a process pool "
                    "or a Dask cluster; write bench.csv, bench.md and bench.png. Finished tasks are cached "
                    "in the output folder: a rerun does only what is missing. Exit status 1 when a task failed.")
    p.add_argument("suite", nargs="?", default="quick",
                   help="quick (plaza2 and three sims), standard (real logs and every sim scenario over "
                        "3 seeds) or a suite TOML file (default quick)")
    p.add_argument("--estimators", "-e", help="estimators separated by commas (default rosam,ekf,deadreckoning)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=V1,V2",
                   help="grid of config overrides (repeatable: the grid is every combination)")
    p.add_argument("--out", metavar="DIR", help="results and cache folder (default results/bench_SUITE)")
    p.add_argument("--time-limit-s", type=float, metavar="S",
                   help="a task running longer fails with a time-limit error (process pool only)")
    add_scheduler_options(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.bench import run_bench
    from rosam.bench.suites import parse_set
    from rosam.commands.compare import folder_name
    from rosam.config import load_config
    from rosam.estimators import parse_estimator_names

    names = parse_estimator_names(args.estimators) if args.estimators else None
    out = Path(args.out) if args.out else Path("results") / f"bench_{folder_name(Path(args.suite).stem)}"
    res = run_bench(args.suite, names, load_config(args.config), args.seeds, parse_set(args.set),
                    args.scheduler, args.workers, out, progress=not args.no_progress,
                    time_limit_s=args.time_limit_s)
    print(f"{len(res.rows)} tasks: {res.cached} cached, {res.ran} run, {len(res.failed)} failed, "
          f"{res.wall_s:.1f} s on {res.scheduler} x {res.workers}")
    for r in res.failed[:5]:
        print(f"  failed: {r['source']} {r['estimator']} seed {r['seed']}: {r['error'].splitlines()[0]}")
    print(f"results in {res.out}/ (bench.csv, bench.md, bench.png)")
    return 1 if res.failed else 0
