"""report.md: every metric per estimator, the source, the configuration and the versions."""
from __future__ import annotations

import json
import platform
from importlib import metadata
from pathlib import Path

from rosam.config import to_dict

# (row label, metrics.json key or a function of the entry, format)
METRIC_ROWS = [
    ("ATE online (m)", "ate_online_m", ".3f"),
    ("ATE final (m)", "ate_final_m", ".3f"),
    ("ATE refined (m)", "ate_refined_m", ".3f"),
    ("ATE final, unaligned (m)", "ate_unaligned_m", ".3f"),
    ("endpoint error (m)", "endpoint_error_m", ".3f"),
    ("anchor RMSE (m)", "anchor_rmse_m", ".3f"),
    ("range residual mean (m)", "range_residual_mean_m", ".3f"),
    ("range residual std (m)", "range_residual_std_m", ".3f"),
    ("RPE per distance, translation RMSE (m)", lambda m: (m.get("rpe_distance") or {}).get("trans_rmse_m"), ".3f"),
    ("RPE per distance, rotation RMSE (deg)", lambda m: (m.get("rpe_distance") or {}).get("rot_rmse_deg"), ".2f"),
    ("RPE per time, translation RMSE (m)", lambda m: (m.get("rpe_time") or {}).get("trans_rmse_m"), ".3f"),
    ("RPE per time, rotation RMSE (deg)", lambda m: (m.get("rpe_time") or {}).get("rot_rmse_deg"), ".2f"),
    ("time offset to truth (s)", "time_offset_s", ".3f"),
    ("pose NEES, online (dof 3)", lambda m: (m.get("pose_nees") or {}).get("mean"), ".2f"),
    ("anchor NEES (dof 2)", lambda m: (m.get("anchor_nees") or {}).get("mean"), ".2f"),
    ("range scale", lambda m: (m.get("calibration") or {}).get("scale"), ".4f"),
    ("range offset (m)", lambda m: (m.get("calibration") or {}).get("offset_m"), ".3f"),
    ("ranges used", "ranges_used", "d"),
    ("ranges rejected", "ranges_rejected", "d"),
    ("events dropped", "events_dropped", "d"),
    ("solver recoveries", "solver_recoveries", "d"),
    ("latency p50 (ms)", lambda m: m["latency_ms"]["p50"], ".3f"),
    ("latency p99 (ms)", lambda m: m["latency_ms"]["p99"], ".3f"),
    ("latency max (ms)", lambda m: m["latency_ms"]["max"], ".3f"),
    ("wall time (s)", "wall_s", ".2f"),
    ("refine time (s)", "refine_s", ".2f"),
    ("realtime factor", "realtime_factor", ".0f"),
]

VERSION_PACKAGES = ["rosam", "numpy", "scipy", "gtsam", "rerun-sdk", "matplotlib"]


def _cell(v, spec: str) -> str:
    if v is None:
        return "-"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def md_table(rows: list[list[str]]) -> str:
    head, body = rows[0], rows[1:]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":--"] + ["--:"] * (len(head) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def metrics_rows(metrics: dict) -> list[list[str]]:
    """Metrics down, estimators across: the table the README shows for each source."""
    names = list(metrics["estimators"])
    rows = [["metric"] + names]
    for label, key, spec in METRIC_ROWS:
        get = key if callable(key) else (lambda m, k=key: m.get(k))
        rows.append([label] + [_cell(get(metrics["estimators"][n]), spec) for n in names])
    return rows


def anchor_rows(metrics: dict) -> list[list[str]] | None:
    ests = metrics["estimators"]
    ids = sorted({a for m in ests.values() for a in m.get("anchor_error_m", {})})
    if not ids:
        return None
    names = [n for n, m in ests.items() if m.get("anchor_error_m")]
    return [["anchor error (m)"] + names] + [[a] + [_cell(ests[n]["anchor_error_m"].get(a), ".3f") for n in names]
                                             for a in ids]


ROBOT_COLUMNS = [("ATE online", "ate_online_m", ".3f"), ("ATE final", "ate_final_m", ".3f"),
                 ("ATE refined", "ate_refined_m", ".3f"), ("ranges used", "ranges_used", "d"),
                 ("rejected", "ranges_rejected", "d"), ("robot-to-robot used", "inter_robot_ranges_used", "d")]


def robot_rows(metrics: dict) -> list[list[str]] | None:
    """Several robots: a row per estimator and robot; None for a run of one robot."""
    ests = {n: m["robots"] for n, m in metrics["estimators"].items() if m.get("robots")}
    if not ests:
        return None
    rows = [["estimator", "robot"] + [c[0] for c in ROBOT_COLUMNS]]
    for n, robots in ests.items():
        for r, m in robots.items():
            rows.append([n, r or "default"] + [_cell(m.get(k), f) for _, k, f in ROBOT_COLUMNS])
    return rows


def evaluation_note(metrics: dict, config) -> str:
    """What the table's figures mean, with the settings that made them."""
    ev = getattr(config, "evaluation", None)
    how = {"se2": "a rigid 2-D (SE(2)) alignment", "sim2": "a similarity (Sim(2), with scale) alignment",
           "origin": "putting the first pose on the truth's", "first_n": "an SE(2) alignment of the first "
           f"{getattr(ev, 'align_n', '?')} poses", "none": "no alignment"}.get(getattr(ev, "align", "se2"), "?")
    rpe = (f"RPE over {ev.rpe_delta_m:g} m of true path and over {ev.rpe_delta_s:g} s, every pose starting a pair, "
           "on the final (refined when there is one) trajectory" if ev is not None else "RPE")
    return (f"ATE: position RMSE after {how} onto ground truth; anchor errors and NEES use the "
            f"trajectory's alignment. {rpe}. Time offset: the shift of the truth that minimises the "
            "aligned ATE (reported, not applied). NEES: mean e^T P^-1 e, consistent at its dof. "
            "Residuals are over the final (refined when there is one) trajectory.")


def versions() -> dict[str, str]:
    """Versions by package metadata: gtsam is never imported outside the smoother."""
    out = {"python": platform.python_version()}
    for pkg in VERSION_PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def report_markdown(metrics: dict, meta, config, config_path: str | None, skipped: dict[str, str],
                    image: str | None = "report.png") -> str:
    has_gt = meta.ground_truth is not None
    parts = [
        f"# rosam compare: {metrics['source']}",
        "",
        f"- source: `{metrics['source']}`" + (f", {meta.description}" if meta.description else ""),
        f"- data: {metrics['duration_s']:.1f} s, {metrics['events']} events"
        + ("" if has_gt else "; no ground truth, so no error metrics"),
        f"- input problems: {', '.join(f'{n} {k}' for k, n in metrics['input_problems'].items()) or 'none'}",
        f"- event stream sha256: `{metrics.get('stream_hash')}` "
        f"({'identical for every estimator' if metrics.get('stream_identical') else 'DIFFERS between estimators'})",
        f"- configuration: {config_path or 'defaults'} (in full below and in config.json)",
    ]
    parts += [f"- skipped: `{n}` ({why})" for n, why in skipped.items()]
    warnings = metrics.get("warnings") or []
    if warnings:
        parts += ["", "## Warnings", ""] + [f"- {w}" for w in warnings]
    parts += ["", "## Metrics", "", md_table(metrics_rows(metrics)), "", evaluation_note(metrics, config)]
    anchors = anchor_rows(metrics)
    if anchors:
        parts += ["", md_table(anchors)]
    robots = robot_rows(metrics)
    if robots:
        parts += ["", "## Robots", "", "Each robot aligned on its own; the metrics table above scores all robots "
                  "together under one alignment.", "", md_table(robots)]
    if image:
        parts += ["", f"![comparison]({image})"]
    parts += ["", "## Versions", "", md_table([["package", "version"]] + [[k, v] for k, v in versions().items()])]
    parts += ["", "## Configuration", "", "<details><summary>config used</summary>", "", "```json",
              json.dumps(to_dict(config), indent=2), "```", "", "</details>", ""]
    return "\n".join(parts)


def write_report_md(path: Path, metrics: dict, meta, config, config_path=None, skipped=None,
                    image: str | None = "report.png") -> Path:
    path.write_text(report_markdown(metrics, meta, config, config_path, skipped or {}, image))
    return path
