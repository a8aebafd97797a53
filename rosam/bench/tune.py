"""`rosam tune`: search an estimator's settings with Optuna over training sources, on the
bench's tasks and executors, then judge the best setting on validation sources beside the
defaults.

A trial is one config; its value is the median of the objective (default the online ATE)
over the training tasks (sources x seeds), a failed task counting as infinitely bad. Trials
run in parallel through Optuna's ask/tell interface: as many in flight as there are workers,
each one's tasks spread over the pool. With more than one trial in flight the order of the
tells, hence the search, depends on timing; with one worker it is reproducible (seeded TPE).

A search space is TOML, one table per setting::

    [ekf.noise.q_xy]
    low = 0.005
    high = 0.1
    log = true
    [ekf.gate.nis_max]
    choices = [3.84, 5.99, 9.0]
    [rosam.window.lag_s]      # empty: the range declared beside the setting (its knob lo..hi)
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from rosam.bench.pool import Pool, TaskRunner
from rosam.bench.run import _lost
from rosam.bench.suites import Suite, expand, nested
from rosam.bench.task import run_task
from rosam.config import Config, merge
from rosam.core.errors import ConfigError, RosamError


@dataclass
class Param:
    key: str  # SECTION.KEY
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: list | None = None

    def distribution(self):
        import optuna.distributions as d

        if self.choices is not None:
            return d.CategoricalDistribution(self.choices)
        if self.integer:
            return d.IntDistribution(int(self.low), int(self.high), log=self.log)
        return d.FloatDistribution(float(self.low), float(self.high), log=self.log)

    def suggest(self, trial):
        if self.choices is not None:
            return trial.suggest_categorical(self.key, self.choices)
        if self.integer:
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.key, float(self.low), float(self.high), log=self.log)


def _lookup(base: Config, parts: list[str]):
    """The config object at a dotted path (a section or a value), or None when there is none."""
    obj = base
    for part in parts:
        if not dataclasses.is_dataclass(obj) or not hasattr(obj, part):
            return None
        obj = getattr(obj, part)
    return obj


def _field(base: Config, key: str):
    *path, name = key.split(".")
    part = _lookup(base, path)
    if not path or not dataclasses.is_dataclass(part):
        raise ConfigError(f"search space key '{key}' is not a SECTION.KEY of the config")
    fields = {f.name: f for f in dataclasses.fields(part)}
    if name not in fields:
        raise ConfigError(f"unknown config key '{key}' in the search space")
    return fields[name], typing.get_type_hints(type(part))[name]


def load_space(path: str | Path, base: Config) -> list[Param]:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise RosamError(f"search space file not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise RosamError(f"search space {p} is not valid TOML: {e}") from None
    params = []
    for section, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"search space {p}: '{section}' must be a table of settings")
        params.extend(_params(section, table, base))
    if not params:
        raise RosamError(f"search space {p} names no setting")
    return params


def _params(prefix: str, table: dict, base: Config) -> list[Param]:
    """Settings are nested by concern ([ekf.noise.q_xy]): a table is a setting's spec when its
    dotted key names a setting, else a section to walk into."""
    out = []
    for name, spec in table.items():
        key = f"{prefix}.{name}"
        if isinstance(spec, dict) and _is_section(base, key):
            out.extend(_params(key, spec, base))
        else:
            out.append(_param(key, spec, base))
    return out


def _is_section(base: Config, key: str) -> bool:
    return dataclasses.is_dataclass(_lookup(base, key.split(".")))


def _param(key: str, spec, base: Config) -> Param:
    f, tp = _field(base, key)
    if not isinstance(spec, dict) or set(spec) - {"low", "high", "log", "choices"}:
        raise ConfigError(f"search space '{key}' wants low/high[/log] or choices")
    knob = f.metadata or {}
    if "choices" in spec or (not spec and knob.get("choices")):
        choices = list(spec.get("choices") or knob["choices"])
        return Param(key, choices=choices)
    low, high = spec.get("low", knob.get("lo")), spec.get("high", knob.get("hi"))
    if low is None or high is None or not low < high:
        raise ConfigError(f"search space '{key}' needs low < high (its knob declares no range)")
    return Param(key, low, high, bool(spec.get("log", False)), integer=tp is int)


@dataclass
class TuneResult:
    params: list[Param]
    objective: str
    best: dict  # SECTION.KEY -> value
    best_value: float
    default_value: float
    best_is_default: bool = False
    trials: list[dict] = field(default_factory=list)  # number, params, value, state
    validation: dict | None = None  # {"defaults": {spec: v}, "best": {spec: v}, medians}

    @property
    def improved(self) -> bool | None:
        if not self.validation:
            return None
        return self.validation["best_median"] < self.validation["defaults_median"]


def _value(result: dict, objective: str) -> float:
    m = result.get("metrics") or {}
    v = m.get(objective)
    return float(v) if v is not None and not result.get("error") else math.inf


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else math.inf


class _Batches:
    """Groups of tasks on one runner, each group's values collected until it is complete."""

    def __init__(self, runner: TaskRunner, objective: str):
        self.runner, self.objective = runner, objective
        self.open: dict = {}

    def submit(self, tag, tasks) -> None:
        self.open[tag] = {"left": len(tasks), "values": {}}
        for t in tasks:
            self.runner.submit(run_task, t, tag=tag)

    def finished(self):
        """(tag, {spec: value}) for every group as its last task ends."""
        for tag, result in self.runner.completed():
            g = self.open[tag]
            g["values"][result["task"].spec] = _value(result, self.objective)
            g["left"] -= 1
            if not g["left"]:
                yield tag, self.open.pop(tag)["values"]


def _defaults(params: list[Param], base: Config) -> dict:
    return {p.key: _lookup(base, p.key.split(".")) for p in params}


def _tell_defaults(study, params: list[Param], base: Config, value: float) -> None:
    """The defaults' training value is a free observation for the sampler, when it lies in
    the space (a default outside the searched range is only the baseline)."""
    import optuna

    if not math.isfinite(value):
        return
    try:
        study.add_trial(optuna.trial.create_trial(
            params=_defaults(params, base), distributions={p.key: p.distribution() for p in params}, value=value))
    except ValueError:
        pass


def tune(train: list[str], estimator: str, params: list[Param], trials: int, base: Config,
         validate: list[str] | None = None, scheduler: str = "processes", workers: int | None = None,
         seeds: int = 1, objective: str = "ate_online_m", seed: int = 0, progress: bool = False) -> TuneResult:
    import optuna
    from tqdm import tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    tasks_for = lambda specs, cfg: expand(Suite("tune", specs), [estimator], cfg, seeds)  # noqa: E731
    res = TuneResult(params, objective, {}, math.inf, math.inf)
    asked: dict[int, tuple] = {}
    with Pool(scheduler, workers) as pool:
        batches = _Batches(TaskRunner(pool, on_lost=_lost), objective)
        batches.submit("defaults", tasks_for(train, base))

        def ask() -> None:
            trial = study.ask()
            flat = {p.key: p.suggest(trial) for p in params}
            asked[trial.number] = (trial, flat)
            batches.submit(trial.number, tasks_for(train, merge(base, nested(flat))))

        for _ in range(min(trials, pool.workers)):
            ask()
        bar = tqdm(total=trials, unit="trial", disable=None if progress else True, leave=False)
        for tag, values in batches.finished():
            value = _median(list(values.values()))
            if tag == "defaults":
                res.default_value = value
                _tell_defaults(study, params, base, value)
                continue
            trial, flat = asked.pop(tag)
            state = "complete" if math.isfinite(value) else "fail"
            study.tell(trial, value if state == "complete" else None,
                       state=optuna.trial.TrialState.COMPLETE if state == "complete" else optuna.trial.TrialState.FAIL)
            res.trials.append({"number": tag, "params": flat, "value": value, "state": state})
            bar.update(1)
            if len(res.trials) + len(asked) < trials:
                ask()
        bar.close()
        done = [t for t in res.trials if t["state"] == "complete"]
        if not done:
            raise RosamError(f"every one of the {trials} trials failed; see the errors with `rosam bench`")
        best = min(done, key=lambda t: (t["value"], t["number"]))
        res.best, res.best_value = best["params"], best["value"]
        if res.default_value <= res.best_value:  # no trial beat the defaults: they stay the best
            res.best, res.best_value, res.best_is_default = _defaults(params, base), res.default_value, True
        if validate:
            batches.submit("defaults", tasks_for(validate, base))
            batches.submit("best", tasks_for(validate, merge(base, nested(res.best))))
            res.validation = dict(batches.finished())
            for k in ("defaults", "best"):
                res.validation[f"{k}_median"] = _median(list(res.validation[k].values()))
    res.trials.sort(key=lambda t: t["number"])
    return res
