"""`rosam tune SOURCES... -e NAME --space FILE.toml --trials N`: Optuna search of an
estimator's settings on the bench's executors; best.toml, trials.csv, tune.md."""
from __future__ import annotations

import time
from pathlib import Path

from rosam.commands.bench import add_scheduler_options


def add_parser(sub) -> None:
    p = sub.add_parser(
        "tune", help="search an estimator's settings with Optuna; write the best as a config TOML",
        description="Minimise the median of an objective (default the online ATE) over the training "
                    "sources with Optuna, trials in parallel on a process pool or a Dask cluster; report "
                    "the best setting on the validation sources beside the defaults and write it as "
                    "best.toml, which --config reads.")
    p.add_argument("sources", nargs="+", help="training sources (plaza1, sim:NAME?k=v, log:PATH ...)")
    p.add_argument("--estimator", "-e", required=True, help="the estimator to tune")
    p.add_argument("--space", required=True, metavar="FILE.toml", help="search space (see README)")
    p.add_argument("--trials", type=int, default=20, metavar="N", help="trials (default 20)")
    p.add_argument("--validate", nargs="+", metavar="SOURCE", help="validation sources")
    p.add_argument("--objective", default="ate_online_m", metavar="METRIC",
                   help="metrics.json field to minimise, median over the sources (default ate_online_m)")
    p.add_argument("--sampler-seed", type=int, default=0, help="seed of Optuna's TPE sampler (default 0)")
    p.add_argument("--out", metavar="DIR", help="results folder (default results/tune_<time>)")
    add_scheduler_options(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.bench.tune import load_space, tune
    from rosam.bench.tune_report import summary_lines, write_outputs
    from rosam.config import load_config
    from rosam.core.errors import RosamError
    from rosam.estimators import parse_estimator_names
    from rosam.results import prepare_out_dir

    names = parse_estimator_names(args.estimator)
    if len(names) != 1:
        raise RosamError("tune takes one estimator")
    if args.trials < 1:
        raise RosamError(f"--trials must be >= 1, got {args.trials}")
    base = load_config(args.config)
    params = load_space(args.space, base)
    out = prepare_out_dir(args.out or Path("results") / f"tune_{time.strftime('%Y-%m-%d_%H%M%S')}")
    res = tune(args.sources, names[0], params, args.trials, base, args.validate, args.scheduler,
               args.workers, args.seeds or 1, args.objective, args.sampler_seed, progress=not args.no_progress)
    print("\n".join(summary_lines(res, args.sources, names[0])))  # first: a full disk must not lose it
    try:
        files = write_outputs(out, res, args.sources, names[0], args.config)
    except OSError as e:
        raise RosamError(f"cannot write {e.filename or out}: {e.strerror or e}; the best setting is printed "
                         "above") from None
    print(f"results in {out}/; use the best setting with: --config {files['toml']}")
    return 0
