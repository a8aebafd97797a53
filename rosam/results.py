"""The results folder of a run: trajectories, the configuration used, metrics, and a table.

Written once here for `run` and `compare` alike (kiss-icp style: DIR/trajectory_NAME.tum,
DIR/config.json, DIR/metrics.json).
"""
from __future__ import annotations

import json
from pathlib import Path

from rosam.config import to_dict
from rosam.core.errors import RosamError
from rosam.core.tum import write_tum


def prepare_out_dir(out: str | Path) -> Path:
    p = Path(out)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RosamError(f"cannot create output folder {p}: {e.strerror}") from None
    return p


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_results(out: Path, result, metrics: dict, config) -> None:
    """TUM trajectories (final, refined when there is one, online), config.json, metrics.json."""
    for name, run in result.runs.items():
        if run.final is not None:
            write_tum(out / f"trajectory_{name}.tum", run.final)
        if run.refined is not None:
            write_tum(out / f"trajectory_{name}_refined.tum", run.refined)
        write_tum(out / f"trajectory_{name}_online.tum", run.online.trajectory())
    write_json(out / "config.json", to_dict(config))
    write_json(out / "metrics.json", metrics)


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


TABLE_COLUMNS = [
    ("ATE online", "ate_online_m", ".3f"), ("ATE final", "ate_final_m", ".3f"),
    ("ATE refined", "ate_refined_m", ".3f"), ("anchors", "anchor_rmse_m", ".3f"),
    ("resid mean", "range_residual_mean_m", ".3f"), ("resid std", "range_residual_std_m", ".3f"),
    ("endpoint", "endpoint_error_m", ".3f"), ("used", "ranges_used", "d"),
    ("rejected", "ranges_rejected", "d"), ("realtime x", "realtime_factor", ".0f"),
]


def metrics_table(metrics: dict) -> list[list[str]]:
    rows = [["estimator"] + [c[0] for c in TABLE_COLUMNS] + ["p99 ms"]]
    for name, m in metrics["estimators"].items():
        rows.append([name] + [_fmt(m.get(k), f) for _, k, f in TABLE_COLUMNS]
                    + [_fmt(m["latency_ms"]["p99"], ".2f")])
    return rows


def format_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def summary_text(metrics: dict) -> str:
    head = f"source {metrics['source']}: {metrics['duration_s']:.1f} s of data, {metrics['events']} events"
    return head + "\n" + format_table(metrics_table(metrics)) + "\n(metres; ATE after rigid 2-D alignment)"
