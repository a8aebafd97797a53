"""`rosam compare [SOURCE]`: every estimator on one pass of a source; metrics, report.md,
report.png and a rerun recording (compare.rrd) in a results folder."""
from __future__ import annotations

from rosam.commands.run import add_common, common_config, pipeline_options
from rosam.results import RESULTS_DIR, default_out_dir, folder_name, link_latest  # noqa: F401 - used by tests
from rosam.sources import DEFAULT_SOURCE


def add_parser(sub) -> None:
    p = sub.add_parser(
        "compare", help="compare estimators on one source: metrics, report and rerun recording",
        description="Feed one source to several estimators in a single pass (identical events) and "
                    "write metrics.json, report.md, report.png and compare.rrd (open it with "
                    "`rerun DIR/compare.rrd`). Without --out: results/<source>_<time>/ and results/latest.")
    p.add_argument("source", nargs="?", default=DEFAULT_SOURCE,
                   help=f"plaza1, plaza2, sim[:NAME][?k=v], log:PATH ... (default {DEFAULT_SOURCE})")
    p.add_argument("--estimators", "-e", default="rosam,ekf,deadreckoning",
                   help="estimators separated by commas; one that cannot be imported is skipped with a "
                        "warning (default rosam,ekf,deadreckoning)")
    p.add_argument("--no-rrd", action="store_true", help="do not write compare.rrd")
    add_common(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from rosam.estimators import parse_estimator_names
    from rosam.pipeline import compare, report_problems
    from rosam.results import summary_text

    names = parse_estimator_names(args.estimators)
    config = common_config(args)
    out = args.out or default_out_dir(args.source)
    res = compare(args.source, names, config, out, config_path=args.config, rrd=not args.no_rrd,
                  **pipeline_options(args))
    if not args.out and res.out is not None:
        link_latest(res.out)
    print(summary_text(res.metrics))
    print(f"event stream sha256 {res.metrics['stream_hash']} (identical for every estimator)"
          if res.metrics["stream_identical"] else "rosam: warning: estimators consumed different events")
    print(f"results in {res.out}/ (report.md, report.png"
          + (f"; open the recording with: rerun {res.out}/compare.rrd)" if "rrd" in res.files else ")"))
    return report_problems(res)
