"""What a bench writes: bench.csv (one row a task), bench.md (medians, worst cases, failures,
the grid's best setting) and bench.png (ATE distributions per estimator and source family)."""
from __future__ import annotations

import csv
import re
import statistics
from pathlib import Path

from rosam.sources import split_spec

ID_COLUMNS = ["source", "estimator", "seed", "setting", "config_hash"]
RUN_COLUMNS = ["stream_hash", "duration_s", "events"]  # metrics.json's top-level fields
TAIL_COLUMNS = ["wall_time_s", "cpu_time_s", "worker", "error"]
# Per-estimator metrics.json entries keyed by anchor id or estimator-specific: in the cache,
# not in the table (their columns would differ from source to source).
NOT_TABULATED = {"anchor_error_m", "anchors", "stats", "per_anchor", "stream_hash"}
OBJECTIVE = "ate_online_m"


def flat_metrics(m: dict | None) -> dict:
    """metrics.json's entry for one estimator as columns: scalars under their names, small
    tables one level down ("latency_ms.p99", "calibration.scale")."""
    out = {}
    for k, v in (m or {}).items():
        if k in NOT_TABULATED:
            continue
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items() if kk not in NOT_TABULATED
                        and not isinstance(vv, (dict, list))})
        elif not isinstance(v, list):
            out[k] = v
    return out


def table_rows(rows: list[dict]) -> tuple[list[str], list[dict]]:
    flats = [flat_metrics(r["metrics"]) for r in rows]
    metric_cols: list[str] = []
    for f in flats:
        metric_cols += [k for k in f if k not in metric_cols]
    cols = ID_COLUMNS + RUN_COLUMNS + metric_cols + TAIL_COLUMNS
    return cols, [{**{c: r.get(c) for c in ID_COLUMNS + RUN_COLUMNS + TAIL_COLUMNS}, **f}
                  for r, f in zip(rows, flats)]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form: the figure to its last digit
    return str(v)


def written(path: Path, write) -> Path:
    """``write(tmp)`` into a temp file beside ``path``, renamed over it: a disk that fills
    leaves no half file, and the error names the file (a file object's OSError names none)."""
    import os
    import tempfile

    from rosam.core.files import umask

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(path)) from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return path


def write_csv(path: Path, rows: list[dict]) -> Path:
    cols, table = table_rows(rows)

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in table:
                w.writerow([_cell(r.get(c)) for c in cols])
    return written(path, write)


def family(spec: str) -> str:
    """plaza1, plaza2 -> plaza; sim:nlos?seed=1 -> sim; pyfg:goats_15 -> pyfg."""
    return re.sub(r"\d+$", "", split_spec(spec)[0]) or spec


def _values(rows: list[dict], metric: str) -> list[float]:
    return [r["metrics"][metric] for r in rows if not r["error"] and r["metrics"]
            and r["metrics"].get(metric) is not None]


def _stat(vals: list[float], fn) -> str:
    return f"{fn(vals):.3f}" if vals else "-"


def _groups(rows: list[dict], keys: tuple[str, ...]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def best_settings(rows: list[dict], metric: str = OBJECTIVE) -> dict[str, list[tuple]]:
    """Per estimator: (median, worst, runs, failures, setting) for each grid point, best first.
    A setting with a failure ranks after every setting without one."""
    out = {}
    for (est,), est_rows in _groups(rows, ("estimator",)).items():
        ranked = []
        for (setting,), rs in _groups(est_rows, ("setting",)).items():
            vals = _values(rs, metric)
            fails = sum(1 for r in rs if r["error"])
            med = statistics.median(vals) if vals else float("inf")
            ranked.append((med, max(vals) if vals else float("inf"), len(rs), fails, setting))
        out[est] = sorted(ranked, key=lambda x: (x[3] > 0, x[0]))
    return out


def markdown(res, title: str, metric: str = OBJECTIVE) -> str:
    rows = res.rows
    settings = sorted({r["setting"] for r in rows})
    lines = [f"# rosam bench: {title}", "",
             f"{len(rows)} tasks ({res.cached} from the cache, {res.ran} run, {len(res.failed)} failed, "
             f"{res.retried} resubmitted after a lost worker) on `{res.scheduler}` with {res.workers} "
             f"worker(s) in {res.wall_s:.1f} s; rosam {res.version}. Metres; ATE after rigid 2-D alignment.", "",
             "## Per source and estimator", "",
             "| source | estimator | " + ("setting | " if len(settings) > 1 else "")
             + "runs | failures | ATE online median | worst | ATE final median | worst | anchor RMSE median | worst |",
             "|---|---|" + ("---|" if len(settings) > 1 else "") + "--:|--:|--:|--:|--:|--:|--:|--:|"]
    for (src, est, setting), rs in _groups(rows, ("source", "estimator", "setting")).items():
        cells = [f"`{src}`", est] + ([setting] if len(settings) > 1 else []) + [
            str(len(rs)), str(sum(1 for r in rs if r["error"]))]
        for m in ("ate_online_m", "ate_final_m", "anchor_rmse_m"):
            vals = _values(rs, m)
            cells += [_stat(vals, statistics.median), _stat(vals, max)]
        lines.append("| " + " | ".join(cells) + " |")
    if len(settings) > 1:
        lines += ["", f"## Best setting of the grid (median {metric} over every source and seed)", "",
                  "| estimator | rank | setting | median | worst | runs | failures |", "|---|--:|---|--:|--:|--:|--:|"]
        for est, ranked in best_settings(rows, metric).items():
            for i, (med, worst, n, fails, setting) in enumerate(ranked, 1):
                s = f"**{setting}**" if i == 1 else setting
                lines.append(f"| {est} | {i} | {s} | {med:.3f} | {worst:.3f} | {n} | {fails} |")
    if res.failed:
        lines += ["", "## Failures", "", "| source | estimator | seed | setting | error |", "|---|---|--:|---|---|"]
        for r in res.failed:
            err = r["error"].splitlines()[0].replace("|", "\\|")
            lines.append(f"| `{r['source']}` | {r['estimator']} | {'' if r['seed'] is None else r['seed']} | "
                         f"{r['setting']} | {err} |")
    return "\n".join(lines) + "\n"


def write_png(path: Path, rows: list[dict], title: str, metric: str = OBJECTIVE) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fams = _groups(rows, ("source",))
    by_family: dict[str, list[dict]] = {}
    for (src,), rs in fams.items():
        by_family.setdefault(family(src), []).extend(rs)
    estimators = list(dict.fromkeys(r["estimator"] for r in rows))
    fig, axes = plt.subplots(1, len(by_family), figsize=(4.2 * len(by_family), 4.2), squeeze=False)
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, (fam, rs) in zip(axes[0], by_family.items()):
        data = [_values([r for r in rs if r["estimator"] == e], metric) for e in estimators]
        shown = [(e, d) for e, d in zip(estimators, data) if d]
        if shown:
            ax.boxplot([d for _, d in shown], tick_labels=[e for e, _ in shown], showfliers=False)
            for i, (_, d) in enumerate(shown, 1):
                ax.plot(i + rng.uniform(-0.15, 0.15, len(d)), d, ".", alpha=0.6, color="C0")
            ax.set_yscale("log")
        fails = sum(1 for r in rs if r["error"])
        cases = len({(r["source"], r["seed"], r["setting"]) for r in rs})
        ax.set_title(f"{fam}: {cases} case(s)" + (f", {fails} failed run(s)" if fails else ""))
        ax.set_ylabel(f"{metric} (m)")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    try:
        return written(path, lambda tmp: fig.savefig(tmp, dpi=110))
    finally:
        plt.close(fig)


def write_outputs(out: Path, res, title: str) -> dict[str, Path]:
    """bench.csv, bench.md, bench.png; an OSError names the file that could not be written."""
    files = {"csv": write_csv(out / "bench.csv", res.rows)}
    files["md"] = written(out / "bench.md", lambda tmp: tmp.write_text(markdown(res, title)))
    files["png"] = write_png(out / "bench.png", res.rows, f"rosam bench {title}: ATE online per estimator")
    return files
