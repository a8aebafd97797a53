"""The pipeline a command (or a user's script) calls: open a source, build the estimators,
run them in one pass, evaluate, and write the results folder (with the report, for `compare`).

The results folder is staged before the computation (an unwritable place fails at once, not
after it) and put in place whole at the end; metrics.json is written once. Ctrl-C during the
pass keeps what was read: it is finished, evaluated and written, marked ``interrupted``.
"""
from __future__ import annotations

import dataclasses
import importlib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rosam.checks import clean_truth, run_warnings
from rosam.config import Config, to_dict
from rosam.core.errors import RosamError, SourceError
from rosam.core.source import EstimatorContext, Source
from rosam.core.validate import meta_problem
from rosam.estimators import make_estimator
from rosam.metrics import run_metrics
from rosam.results import ResultsFolder, sanitize_metrics, write_results
from rosam.runner import RunResult, run_estimators
from rosam.sources import open_source
from rosam.sources.sim_config import SimConfig


@dataclass
class PipelineResult:
    source: Source
    result: RunResult
    metrics: dict
    out: Path | None
    config: Config | None = None  # the configuration actually used (source-name options included)
    files: dict[str, Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # estimator -> why it was not run

    @property
    def pipeline(self) -> "PipelineResult":  # `compare` callers read res.pipeline.source
        return self

    @property
    def interrupted(self) -> bool:
        return self.result.interrupted


CompareResult = PipelineResult


def build_estimators(names: list[str], config: Config, source: Source) -> dict:
    context = EstimatorContext.from_meta(source.meta, use_known_anchors=config.run.use_known_anchors)
    robots = list(source.meta.robots)
    return {name: make_estimator(name, config, context, robots) for name in names}


def effective_config(config: Config, source: Source) -> Config:
    """``config`` with what the source name set: `sim:loop?field_size=20` runs scenario loop
    with a 20 m field, and config.json must say so, not the [sim] section's defaults."""
    settings = source.meta.extra.get("settings") if source.meta.extra.get("scenario") else None
    if isinstance(settings, dict):
        return dataclasses.replace(config, sim=SimConfig(**settings))
    return config


def run_pipeline(spec: str | Source, names: list[str], config: Config, out: str | Path | None = None,
                 refine: bool | None = None, progress: bool | None = None,
                 render: Callable[[Path, PipelineResult], dict] | None = None,
                 stream_hash: bool = False, truth: str | Path | None = None,
                 bag_out: str | Path | None = None) -> PipelineResult:
    """One pass of ``spec`` through ``names``; metrics; the results folder in ``out`` (and
    ``render(folder, result)``'s files, e.g. the report) when ``out`` is given. ``truth``: a TUM
    file of ground truth replacing the source's own; ``bag_out``: the run as a ROS 2 bag too."""
    source = open_source(spec, config) if isinstance(spec, str) else spec
    truth_warnings = [use_truth_file(source.meta, truth)] if truth is not None else []
    problem = meta_problem(source.meta)
    if problem:
        raise SourceError(f"{spec if isinstance(spec, str) else source.meta.name}: {problem}")
    truth_warnings.append(clean_truth(source.meta))
    truth_warning = "; ".join(w for w in truth_warnings if w) or None
    folder = ResultsFolder(out) if out is not None else None
    bag = None
    try:
        if bag_out is not None:
            from rosam.bagout.writer import BagOut
            bag = BagOut(bag_out)
            bag.truth(source.meta.ground_truth)
        label = spec if isinstance(spec, str) else source.meta.name
        res = _compute(source, label, names, config, refine, progress, stream_hash, truth_warning,
                       on_event=bag.on_event if bag is not None else None)
        bag_error = None
        if bag is not None:
            try:
                res.files["bag"] = bag.finish(res.result)
            except RosamError as e:  # a full disk: the bag is dropped, the results still written
                bag_error = e
            bag = None
        if folder is not None:
            try:
                write_results(folder.path, res.result, res.metrics, to_dict(res.config))
                if render is not None:
                    res.files.update(render(folder.path, res))
                res.out = folder.commit()
            except OSError as e:  # a full disk, a quota: the old results stay, this run's are dropped
                kept = "earlier results there are left as they were" if folder.had_results else "nothing was written"
                raise RosamError(f"cannot write results to {out}: {e.strerror or e}; {kept}") from None
            res.files = {k: p if k == "bag" else res.out / p.name for k, p in res.files.items()}
            folder = None
        if bag_error is not None:
            raise RosamError(f"{bag_error}" + (f" (the results are in {res.out})" if res.out else ""))
        return res
    finally:
        if folder is not None:
            folder.abort()
        if bag is not None:
            bag.abort()


def use_truth_file(meta, path: str | Path) -> str | None:
    """``--gt FILE``: the TUM file's poses become the source's ground truth (its known anchor
    truth kept); a warning saying how many lines were skipped, or None."""
    from rosam.core.source import GroundTruth
    from rosam.core.tum import read_tum_lenient

    traj, bad, first = read_tum_lenient(path)
    old = meta.ground_truth
    meta.ground_truth = GroundTruth(traj, dict(old.anchors) if old is not None else {})
    return f"ground truth {path}: {bad} unreadable line(s) skipped ({first})" if bad else None


def _compute(source: Source, label: str, names, config: Config, refine, progress, stream_hash,
             truth_warning: str | None = None, on_event=None) -> PipelineResult:
    estimators = build_estimators(names, config, source)
    result = run_estimators(
        source, estimators,
        progress=config.run.progress if progress is None else progress,
        refine=config.run.refine if refine is None else refine,
        limits=config.input, on_event=on_event,
    )
    if result.n_events == 0:
        why = f" ({source.problems.summary()})" if source.problems else ""
        raise SourceError(f"source {label} gave no usable events{why}; nothing written")
    metrics = run_metrics(result, config.evaluation)
    if stream_hash:
        add_stream_hash(metrics, result)
    metrics["interrupted"] = result.interrupted
    metrics["warnings"] = ([truth_warning] if truth_warning else []) + run_warnings(result, metrics, config)
    metrics = sanitize_metrics(metrics)
    return PipelineResult(source, result, metrics, None, effective_config(config, source))


def add_stream_hash(metrics: dict, result) -> dict:
    """metrics.json gains each estimator's hash of the events it consumed and the stream's
    hash; ``stream_identical`` compares the estimators' own hashes, so it can be false."""
    hashes = {name: run.stream_hash for name, run in result.runs.items()}
    for name, h in hashes.items():
        metrics["estimators"][name]["stream_hash"] = h
    distinct = set(hashes.values())
    metrics["stream_identical"] = len(distinct) == 1
    metrics["stream_hash"] = distinct.pop() if len(distinct) == 1 else None
    return metrics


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


def compare(spec, names: list[str], config, out: str | Path | None, config_path: str | None = None,
            refine: bool | None = None, progress: bool | None = None, png: bool = True,
            rrd: bool = True, stream=None, truth: str | Path | None = None,
            bag_out: str | Path | None = None) -> PipelineResult:
    """Every importable estimator in ``names`` on one pass of ``spec``; the results folder
    (trajectories, config.json, metrics.json with the stream hash) and the report in ``out``."""
    from rosam.report import write_report

    ok, skipped = available_estimators(names)
    for name, why in skipped.items():
        print(f"rosam: warning: skipping estimator '{name}': {why}", file=stream or sys.stderr)
    if not ok:
        raise RosamError(f"none of the estimators {', '.join(names)} can be imported")

    def render(folder: Path, res: PipelineResult) -> dict:
        return write_report(folder, res, res.config, config_path, skipped, png=png, rrd=rrd)

    res = run_pipeline(spec, ok, config, out=out, refine=refine, progress=progress, render=render,
                       stream_hash=True, truth=truth, bag_out=bag_out)
    res.skipped = skipped
    return res


def report_problems(res_or_source, stream=None) -> int:
    """Print what went wrong (bad input met, warnings, internal errors, an interruption); the
    exit status to use: 130 after Ctrl-C, 2 when a problem is fatal (a malformed log line)
    or an estimator failed internally, 0 otherwise. The results were written either way, so
    nothing that was read is lost."""
    stream = stream or sys.stderr
    res = res_or_source if isinstance(res_or_source, PipelineResult) else None
    source = res.source if res is not None else res_or_source
    status = _print_input_problems(source, stream)
    if res is None:
        return status
    for w in res.metrics.get("warnings", []):
        print(f"rosam: warning: {w}", file=stream)
    if any(m.get("internal_errors") for m in res.metrics["estimators"].values()):
        status = 2
    if res.interrupted:
        where = f"; results so far in {res.out}/" if res.out is not None else ""
        print(f"rosam: interrupted after {res.result.duration_s:.1f} s of data{where}", file=stream)
        status = 130
    return status


def _print_input_problems(source: Source, stream) -> int:
    p = source.problems
    if not p:
        return 0
    print(f"rosam: warning: input problems: {p.summary()}", file=stream)
    for msg in p.messages[:5]:
        print(f"  {msg}", file=stream)
    if p.total() > 5:
        print(f"  ... {p.total() - 5} more", file=stream)
    return 2 if p.fatal else 0
