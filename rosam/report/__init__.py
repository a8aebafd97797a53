"""What `rosam compare` writes beside metrics.json: report.md, report.png and compare.rrd.

One module per output (``markdown``, ``figure``, ``recording``), all drawn from the same
``rosam.pipeline.PipelineResult`` and the same alignment (``geometry``), so the picture, the
recording and the table can never disagree. matplotlib and rerun are imported inside the
functions that need them, so importing this package costs nothing.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass, field
from pathlib import Path

from rosam.core.errors import RosamError

DEFAULT_ESTIMATORS = ["rosam", "ekf", "deadreckoning"]


@dataclass
class CompareResult:
    pipeline: object  # rosam.pipeline.PipelineResult
    metrics: dict  # metrics.json as written, with the stream hash
    out: Path | None
    files: dict[str, Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # estimator -> why it was not run


def available_estimators(names: list[str]) -> tuple[list[str], dict[str, str]]:
    """Split ``names`` into the estimators that import and those that do not (with why), so a
    comparison runs with what exists rather than failing on a component not yet installed."""
    from rosam.estimators import ESTIMATORS

    ok, skipped = [], {}
    for name in names:
        module, cls_name, _, _ = ESTIMATORS[name]
        try:
            getattr(importlib.import_module(module), cls_name)
        except (ImportError, AttributeError) as e:
            skipped[name] = f"cannot be imported: {e}"
        else:
            ok.append(name)
    return ok, skipped


def add_stream_hash(metrics: dict, result) -> dict:
    """metrics.json gains each estimator's hash of the events it consumed and the stream's
    hash; ``stream_identical`` is the proof that every estimator read the same events."""
    hashes = {name: run.stream_hash for name, run in result.runs.items()}
    for name, h in hashes.items():
        metrics["estimators"][name]["stream_hash"] = h
    distinct = set(hashes.values())
    metrics["stream_hash"] = distinct.pop() if len(distinct) == 1 else None
    metrics["stream_identical"] = len(set(hashes.values())) == 1
    return metrics


def write_report(out: Path, res, config, config_path: str | None = None, skipped: dict | None = None,
                 png: bool = True, rrd: bool = True) -> dict[str, Path]:
    """report.png, compare.rrd and report.md for a pipeline result already run."""
    from rosam.report.geometry import estimator_views
    from rosam.report.markdown import write_report_md

    result, meta = res.result, res.source.meta
    views = estimator_views(result)
    files: dict[str, Path] = {}
    if png:
        from rosam.report.figure import write_report_png

        title = f"rosam compare: {meta.name}, {result.duration_s:.0f} s, {result.n_events} events"
        files["png"] = write_report_png(out / "report.png", views, meta, title)
    if rrd:
        from rosam.report.recording import write_recording

        t0 = result.first_t or 0.0
        files["rrd"] = write_recording(out / "compare.rrd", views, meta, t0, result.last_t or t0)
    files["md"] = write_report_md(out / "report.md", res.metrics, meta, config, config_path, skipped,
                                  image="report.png" if png else None)
    return files


def compare(spec, names: list[str], config, out: str | Path | None, config_path: str | None = None,
            refine: bool | None = None, progress: bool | None = None, png: bool = True,
            rrd: bool = True, stream=None) -> CompareResult:
    """Every importable estimator in ``names`` on one pass of ``spec``; the results folder
    (trajectories, config.json, metrics.json with the stream hash) and the report in ``out``."""
    from rosam.pipeline import run_pipeline
    from rosam.results import prepare_out_dir, write_json, write_results

    ok, skipped = available_estimators(names)
    for name, why in skipped.items():
        print(f"rosam: warning: skipping estimator '{name}': {why}", file=stream or sys.stderr)
    if not ok:
        raise RosamError(f"none of the estimators {', '.join(names)} can be imported")
    res = run_pipeline(spec, ok, config, out=None, refine=refine, progress=progress)
    res.metrics = add_stream_hash(res.metrics, res.result)
    files: dict[str, Path] = {}
    out_dir = None
    if out is not None:
        out_dir = prepare_out_dir(out)
        write_results(out_dir, res.result, res.metrics, config)
        write_json(out_dir / "metrics.json", res.metrics)
        files = write_report(out_dir, res, config, config_path, skipped, png=png, rrd=rrd)
    res.out = out_dir
    return CompareResult(res, res.metrics, out_dir, files, skipped)
