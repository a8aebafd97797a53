"""What `rosam compare` writes beside metrics.json: report.md, report.png and compare.rrd.

Rendering only: ``rosam.pipeline.compare`` runs the estimators, writes the results folder
(metrics.json once) and calls ``write_report`` on the folder being written.

One module per output (``markdown``, ``figure``, ``recording``), all drawn from the same
``rosam.pipeline.PipelineResult`` and the same alignment (``geometry``), so the picture, the
recording and the table can never disagree. matplotlib and rerun are imported inside the
functions that need them, so importing this package costs nothing.
"""
from __future__ import annotations

import importlib
from pathlib import Path


DEFAULT_ESTIMATORS = ["rosam", "ekf", "deadreckoning"]


def __getattr__(name):
    """`compare`, `available_estimators`, `add_stream_hash` and `CompareResult` moved to
    rosam.pipeline (the pipeline orchestrates, the report renders); still importable here."""
    if name in ("compare", "available_estimators", "add_stream_hash", "CompareResult"):
        return getattr(importlib.import_module("rosam.pipeline"), name)
    raise AttributeError(name)


def write_report(out: Path, res, config, config_path: str | None = None, skipped: dict | None = None,
                 png: bool = True, rrd: bool = True) -> dict[str, Path]:
    """report.png, compare.rrd and report.md for a pipeline result already run."""
    from rosam.report.geometry import estimator_views
    from rosam.report.markdown import write_report_md

    result, meta = res.result, res.source.meta
    views = estimator_views(result, getattr(config, "evaluation", None))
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
