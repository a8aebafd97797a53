"""The pipeline a command (or a user's script) calls: open a source, build the estimators,
run them in one pass, evaluate, and write the results folder."""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from rosam.config import Config
from rosam.core.source import EstimatorContext, Source
from rosam.estimators import make_estimator
from rosam.metrics import run_metrics
from rosam.results import prepare_out_dir, write_results
from rosam.runner import RunResult, run_estimators
from rosam.sources import open_source


@dataclass
class PipelineResult:
    source: Source
    result: RunResult
    metrics: dict
    out: Path | None


def build_estimators(names: list[str], config: Config, source: Source) -> dict:
    context = EstimatorContext.from_meta(source.meta, use_known_anchors=config.run.use_known_anchors)
    return {name: make_estimator(name, config, context) for name in names}


def run_pipeline(spec: str | Source, names: list[str], config: Config, out: str | Path | None = None,
                 refine: bool | None = None, progress: bool | None = None) -> PipelineResult:
    source = open_source(spec, config) if isinstance(spec, str) else spec
    out_dir = prepare_out_dir(out) if out is not None else None
    estimators = build_estimators(names, config, source)
    result = run_estimators(
        source, estimators,
        progress=config.run.progress if progress is None else progress,
        refine=config.run.refine if refine is None else refine,
    )
    metrics = run_metrics(result)
    if out_dir is not None:
        write_results(out_dir, result, metrics, config)
    return PipelineResult(source, result, metrics, out_dir)


def report_problems(source: Source, stream=sys.stderr) -> int:
    """Print what bad input was met (counts and the first messages); the exit status to use:
    2 when a problem is fatal (a malformed log line), 0 otherwise. The results were written
    either way, so nothing that was read is lost."""
    p = source.problems
    if not p:
        return 0
    print(f"rosam: warning: input problems: {p.summary()}", file=stream)
    for msg in p.messages[:5]:
        print(f"  {msg}", file=stream)
    if p.total() > 5:
        print(f"  ... {p.total() - 5} more", file=stream)
    return 2 if p.fatal else 0
