"""One visual language for report.png, compare.rrd and the live viewer.

Each estimator has one colour everywhere (by name, so it does not depend on the order the
estimators ran in); which trajectory of it is drawn is a shade of that colour: ``online`` a
light tint (and dotted in matplotlib), ``final`` the colour itself, ``refined`` a deeper
shade. Sizes are in UI points (pixels at 100 % scaling), so lines stay thin at every zoom:
matplotlib takes them as points, rerun as ``rr.Radius.ui_points`` (a radius: half the width).
Pure Python, no matplotlib or rerun import.
"""
from __future__ import annotations

from collections.abc import Sequence

# Matplotlib's tab10, assigned by name to the estimators rosam knows, in order to the rest.
TAB10 = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf"]
ESTIMATOR_COLORS = {"rosam": "#1f77b4", "ekf": "#ff7f0e", "deadreckoning": "#2ca02c"}
# Neutral grey: reads on matplotlib's white and on rerun's near-black background alike.
TRUTH_COLOR = "#9a9a9a"

# how far a trajectory kind's shade is mixed towards white (+) or black (-)
KIND_MIX = {"online": 0.45, "final": 0.0, "refined": -0.3}
# matplotlib dash style per kind (rerun has no dashes: it relies on the shade)
KIND_DASH = {"online": ":", "final": "-", "refined": "-"}

# line widths and point sizes, UI points
WIDTH_PT = {"truth": 3.0, "online": 1.0, "final": 1.5, "refined": 1.5, "ellipse": 1.0, "series": 1.5}
POINT_PT = {"anchor": 5.0, "true_anchor": 6.0, "pose": 7.0, "series": 2.0}

# colour names for rerun's text legend: its spatial views draw no legend, and a browser's
# fonts may lack coloured emoji squares
COLOR_NAMES = {"#1f77b4": "blue", "#ff7f0e": "orange", "#2ca02c": "green", "#d62728": "red", "#9467bd": "purple",
               "#8c564b": "brown", "#e377c2": "pink", "#bcbd22": "olive", "#17becf": "cyan", TRUTH_COLOR: "grey"}


def estimator_color(name: str, others: list[str] | None = None) -> str:
    """The estimator's colour; an unknown name takes the next tab10 colour not already used
    by a known one (``others``: every name being drawn, for a stable assignment)."""
    if name in ESTIMATOR_COLORS:
        return ESTIMATOR_COLORS[name]
    free = [c for c in TAB10 if c not in ESTIMATOR_COLORS.values()]
    unknown = sorted(n for n in (others or [name]) if n not in ESTIMATOR_COLORS) or [name]
    i = unknown.index(name) if name in unknown else 0
    return free[i % len(free)]


def rgb(hex_color: str) -> list[int]:
    h = hex_color.lstrip("#")
    return [int(h[i:i + 2], 16) for i in (0, 2, 4)]


def to_hex(rgb_values) -> str:
    return "#" + "".join(f"{int(round(min(max(v, 0), 255))):02x}" for v in rgb_values)


def mix(hex_color: str, amount: float) -> str:
    """``amount`` > 0 tints towards white, < 0 shades towards black (0..1 of the way)."""
    c = rgb(hex_color)
    target = 255.0 if amount > 0 else 0.0
    a = abs(amount)
    return to_hex([v + (target - v) * a for v in c])


def kind_color(base: str, kind: str) -> str:
    return mix(base, KIND_MIX.get(kind, 0.0))


def shades(base: str, n: int) -> list[str]:
    """n distinguishable shades of one colour (series per anchor of one estimator)."""
    if n <= 1:
        return [base]
    return [mix(base, -0.35 + 0.8 * i / (n - 1)) for i in range(n)]


def legend_markdown(entries: list[tuple[str, str]], notes: Sequence[str] = ()) -> str:
    """A markdown legend for rerun's TextDocumentView: one line per (colour, text)."""
    lines = [f"- *{COLOR_NAMES.get(c, c)}*: {text}" for c, text in entries]
    return "\n".join(lines + [""] + [f"{n}  " for n in notes])
