"""`rosam compare [SOURCE]`: every estimator on one pass of a source; metrics, report.md,
report.png and a rerun recording (compare.rrd) in a results folder."""
from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

from rosam.commands.run import add_common
from rosam.sources import DEFAULT_SOURCE

RESULTS_DIR = Path("results")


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


def folder_name(spec: str) -> str:
    """A file-system-safe name for a source spec: 'sim:nlos?seed=3' -> 'sim_nlos_seed-3'."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", spec.replace("=", "-")).strip("_.")
    return name[-60:] or "source"


def default_out_dir(spec: str, root: Path = RESULTS_DIR) -> Path:
    stamp = time.strftime("%Y-%m-%d_%H%M%S")
    out = root / f"{folder_name(spec)}_{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = root / f"{folder_name(spec)}_{stamp}_{n}"
    return out


def link_latest(out: Path, root: Path = RESULTS_DIR) -> Path | None:
    """``root/latest`` -> the newest results folder (replaced atomically); None when a real
    file or folder is in the way."""
    latest = root / "latest"
    if latest.exists() and not latest.is_symlink():
        print(f"rosam: warning: {latest} is not a symlink; left alone", file=sys.stderr)
        return None
    tmp = root / f".latest.{os.getpid()}"
    try:
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(out.name if out.parent.resolve() == root.resolve() else out.resolve())
        os.replace(tmp, latest)
    except OSError as e:
        print(f"rosam: warning: cannot link {latest}: {e.strerror}", file=sys.stderr)
        return None
    return latest


def main(args) -> int:
    from rosam.config import load_config
    from rosam.estimators import parse_estimator_names
    from rosam.pipeline import report_problems
    from rosam.report import compare
    from rosam.results import summary_text

    names = parse_estimator_names(args.estimators)
    config = load_config(args.config)
    out = Path(args.out) if args.out else default_out_dir(args.source)
    res = compare(args.source, names, config, out, config_path=args.config,
                  refine=False if args.no_refine else None,
                  progress=False if args.no_progress else None, rrd=not args.no_rrd)
    if not args.out:
        link_latest(res.out)
    print(summary_text(res.metrics))
    print(f"event stream sha256 {res.metrics['stream_hash']} (identical for every estimator)"
          if res.metrics["stream_identical"] else "rosam: warning: estimators consumed different events")
    print(f"results in {res.out}/ (report.md, report.png"
          + (f"; open the recording with: rerun {res.out}/compare.rrd)" if "rrd" in res.files else ")"))
    return report_problems(res.pipeline.source)
