"""What `rosam tune` writes: best.toml (a config file `--config` reads: the base config's
own settings with the tuned ones over them), trials.csv and tune.md."""
from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

from rosam.bench.report import written
from rosam.bench.suites import nested


def _deep_update(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_update(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def best_toml(res, base_path: str | None, header: list[str]) -> str:
    import tomli_w

    base = tomllib.loads(Path(base_path).read_text()) if base_path else {}
    body = tomli_w.dumps(_deep_update(base, nested(res.best)))
    return "".join(f"# {line}\n" for line in header) + "\n" + body


def _fmt(v: float) -> str:
    return f"{v:.4f}" if math.isfinite(v) else "failed"


def summary_lines(res, train: list[str], estimator: str) -> list[str]:
    lines = [f"{len(res.trials)} trials of {estimator} on {', '.join(train)}; objective median {res.objective}",
             f"training: defaults {_fmt(res.default_value)}, best {_fmt(res.best_value)}",
             "best setting: " + " ".join(f"{k}={v!r}" for k, v in res.best.items())
             + (" (the defaults: no trial beat them on the training sources)" if res.best_is_default else "")]
    v = res.validation
    if v:
        verdict = "improves on" if res.improved else "does NOT improve on"
        lines.append(f"validation: defaults {_fmt(v['defaults_median'])}, best {_fmt(v['best_median'])}: "
                     f"the best setting {verdict} the defaults")
    return lines


def write_trials_csv(path: Path, res) -> Path:
    keys = [p.key for p in res.params]

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["trial", *keys, res.objective, "state"])
            for t in res.trials:
                w.writerow([t["number"], *(repr(t["params"][k]) for k in keys), repr(t["value"]), t["state"]])
    return written(path, write)


def write_md(path: Path, res, train: list[str], estimator: str) -> Path:
    lines = ["# rosam tune", ""] + [f"- {s}" for s in summary_lines(res, train, estimator)]
    if res.validation:
        lines += ["", "| validation source | defaults | best |", "|---|--:|--:|"]
        for spec in res.validation["defaults"]:
            lines.append(f"| `{spec}` | {_fmt(res.validation['defaults'][spec])} | "
                         f"{_fmt(res.validation['best'].get(spec, math.inf))} |")
    keys = [p.key for p in res.params]
    lines += ["", "| trial | " + " | ".join(keys) + f" | {res.objective} |", "|--:|" + "--:|" * (len(keys) + 1)]
    for t in res.trials:
        lines.append(f"| {t['number']} | " + " | ".join(f"{t['params'][k]:.4g}" if isinstance(t['params'][k], float)
                                                    else str(t['params'][k]) for k in keys)
                     + f" | {_fmt(t['value'])} |")
    text = "\n".join(lines) + "\n"
    written(path, lambda tmp: tmp.write_text(text))
    return path


def write_outputs(out: Path, res, train: list[str], estimator: str, base_path: str | None) -> dict[str, Path]:
    header = summary_lines(res, train, estimator)
    """best.toml, trials.csv, tune.md, each whole or not at all; an OSError names its file."""
    text = best_toml(res, base_path, ["rosam tune: the best setting found", *header])
    return {"toml": written(out / "best.toml", lambda tmp: tmp.write_text(text)),
            "csv": write_trials_csv(out / "trials.csv", res),
            "md": write_md(out / "tune.md", res, train, estimator)}
