"""`rosam run SOURCE --estimator NAME --out DIR`: one source through one or more estimators."""
from __future__ import annotations

from rosam.sources import DEFAULT_SOURCE


def add_common(p) -> None:
    """Options shared by `run` and `compare`."""
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.add_argument("--out", metavar="DIR", help="results folder, replaced whole when the run ends "
                   "(default results/<source>_<time>/, with results/latest pointing at it)")
    p.add_argument("--no-refine", action="store_true",
                   help="skip the final global batch refinement of smoothers on finite sources")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--gt", metavar="FILE.tum", help="ground truth as a TUM file, for any source "
                   "(replaces the source's own; on the source's clock)")
    p.add_argument("--align", metavar="METHOD", help="alignment before scoring: se2 (default), sim2, origin, "
                   "first_n, none (sets evaluation.align)")
    p.add_argument("--bag-out", metavar="FILE", help="also write the estimates (and the input) as a ROS 2 bag: "
                   "FILE.mcap, or FILE.db3 for sqlite3")


def common_config(args):
    """The configuration of `run` and `compare`: the file, then --align."""
    from rosam.config import load_config, merge

    config = load_config(args.config)
    if args.align is not None:
        config = merge(config, {"evaluation": {"align": args.align}})
    return config


def pipeline_options(args) -> dict:
    """The keyword arguments of ``run_pipeline`` / ``compare`` that the common options set."""
    return dict(refine=False if args.no_refine else None, progress=False if args.no_progress else None,
                truth=args.gt, bag_out=args.bag_out)


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run estimators on a source and write trajectories and metrics",
                       description="Feed one source to one or more estimators in a single pass.")
    p.add_argument("source", nargs="?", default=DEFAULT_SOURCE,
                   help=f"plaza1, plaza2, sim[:NAME][?k=v], log:PATH ... (default {DEFAULT_SOURCE})")
    p.add_argument("--estimator", "-e", default="rosam",
                   help="estimator name, or several separated by commas (default rosam)")
    add_common(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.estimators import parse_estimator_names
    from rosam.pipeline import report_problems, run_pipeline
    from rosam.results import default_out_dir, link_latest, summary_text

    names = parse_estimator_names(args.estimator)
    config = common_config(args)
    res = run_pipeline(args.source, names, config, out=args.out or default_out_dir(args.source),
                       **pipeline_options(args))
    if not args.out and res.out is not None:
        link_latest(res.out)
    print(summary_text(res.metrics))
    print(f"results in {res.out}/" + (f"; bag in {args.bag_out}" if args.bag_out else ""))
    return report_problems(res)
