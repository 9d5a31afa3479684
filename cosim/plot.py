"""PNGs: chosen variables of a result and the metrics of a sweep.

A result's plot has one axis per unit (or per list of names), labelled with what it shows
and its unit, the unit scaled to the range of the values (a 2 m move in m, a gap of 3 mm
in mm); traces that share an axis differ in line style and carry markers at staggered
points, so identical traces stay visible; discrete variables (unitless and whole-numbered:
Booleans, Integer choices) are drawn as steps, held until the next point."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .results import LoadedResult  # noqa: E402

#: units that take a prefix (milli, micro) when their values are small
PREFIXED = ("m", "rad", "A", "V", "W", "N", "Wb", "T")
#: what a unit measures, for the axis label
QUANTITIES = {"m": "length", "rad": "angle", "A": "current", "V": "voltage", "W": "power",
              "N": "force", "m/s": "speed", "m/s2": "acceleration", "rad/s": "angular speed",
              "kg": "mass", "s": "time", "Wb": "flux linkage", "T": "flux density",
              "Ohm": "resistance", "H": "inductance", "1": "ratio"}
#: line styles and markers of the traces on one axis, in turn
STYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "v", "D", "x")
#: markers per trace
MARKS = 12
#: a result's plot: the margins around its axes, inches (room for tick labels of up to
#: 7 characters, the unit and the title), and the gap between axes, as a fraction of an
#: axis's height. Fixed, so that drawing lays the ticks out once: `fig.tight_layout()`,
#: which measures every label first, cost 0.2 s of 0.45 s for the 2 m move
LEFT, RIGHT, BOTTOM, TOP, TITLE, GAP = 0.9, 0.2, 0.5, 0.15, 0.3, 0.12


def warm_up() -> None:
    """Draw a small figure with text into memory: loads the fonts and the renderer, as
    `plot_worker` does before the run's data arrive."""
    import io

    fig, ax = plt.subplots(figsize=(2, 1))
    try:
        ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
        ax.set_ylabel("[mm]")
        ax.legend(loc="best", fontsize="small")
        fig.subplots_adjust(left=0.3, bottom=0.3)
        fig.savefig(io.BytesIO(), dpi=110)
    finally:
        plt.close(fig)


def plot_result(result: LoadedResult, variables: list, path: Path, title: str = "") -> Path:
    """Plot variables against time. A list of names is one axis; plain names that share
    a unit share an axis."""
    names = [n for v in variables for n in (v if isinstance(v, (list, tuple)) else [v])]
    missing = [v for v in names if v not in result.columns]
    if missing:
        raise KeyError(f"not in the result: {', '.join(missing)}")
    groups: dict[str, list[str]] = {}
    for v in variables:
        if isinstance(v, (list, tuple)):
            groups[f"group {len(groups)}"] = list(v)
        else:
            groups.setdefault(result.units.get(v, ""), []).append(v)
    fig, axes = plt.subplots(len(groups), 1, sharex=True, squeeze=False,
                             figsize=(8, 2.2 + 1.8 * len(groups)))
    tmp = path.with_name(path.stem + ".part.png")
    try:
        _draw(result, groups, axes, title, fig)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(tmp, dpi=110)
        tmp.replace(path)
    finally:  # also on Ctrl-C: no figure left open, no half-written PNG
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def scaled_unit(unit: str, values: list[np.ndarray]) -> tuple[float, str]:
    """(factor, unit shown) for values in ``unit``: m for a peak of 0.1 m and more, mm
    down to 0.1 mm, um below (likewise for the other `PREFIXED` units)."""
    finite = [np.abs(v[np.isfinite(v)]) for v in values]
    peak = max((float(v.max()) for v in finite if v.size), default=0.0)
    if unit not in PREFIXED or peak == 0.0 or peak >= 0.1:
        return 1.0, unit
    return (1e3, f"m{unit}") if peak >= 1e-4 else (1e6, f"\u00b5{unit}")


def is_discrete(unit: str, values: np.ndarray) -> bool:
    """A variable without unit whose values are whole numbers (a Boolean, an Integer)."""
    finite = values[np.isfinite(values)]
    return unit == "" and finite.size > 0 and bool(np.all(finite == np.round(finite)))


def axis_label(names: list[str], unit: str, shown: str, discrete: bool = False) -> str:
    """What the axis shows and its unit: the variables (without their component and
    index, while they are few) and the quantity their unit measures; short enough to
    fit along the axis."""
    bases = list(dict.fromkeys(n.split(".", 1)[-1].split("[")[0] for n in names))
    what = ", ".join(bases) if len(bases) <= 3 else f"{len(names)} variables"
    if not unit:
        return f"{what} (state)" if discrete else f"{what} [-]"
    quantity = QUANTITIES.get(unit)
    label = f"{what}: {quantity} [{shown}]" if quantity else f"{what} [{shown}]"
    return label if len(label) <= 30 or not quantity else f"{quantity} [{shown}]"


def _draw(result: LoadedResult, groups: dict[str, list[str]], axes: Any, title: str,
          fig: Any) -> None:
    t = result["time"]
    every = max(1, len(t) // MARKS)
    for ax, names in zip(axes[:, 0], groups.values()):
        unit = result.units.get(names[0], "")
        scale, shown = scaled_unit(unit, [result[n] for n in names])
        discrete = [is_discrete(unit, result[n]) for n in names]
        for k, name in enumerate(names):
            ax.plot(t, result[name] * scale, label=name, linewidth=1.0,
                    linestyle=STYLES[k % len(STYLES)], marker=MARKERS[k % len(MARKERS)],
                    markersize=3.5, markevery=(k * every // len(names), every),
                    drawstyle="steps-post" if discrete[k] else "default")
        ax.set_ylabel(axis_label(names, unit, shown, all(discrete)))
        if all(discrete) and all(np.isin(result[n], (0.0, 1.0)).all() for n in names):
            ax.set_yticks([0.0, 1.0], ["false", "true"])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, y=1.0 - 0.08 / fig.get_figheight(), va="top")
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=LEFT / width, right=1.0 - RIGHT / width, bottom=BOTTOM / height,
                        top=1.0 - (TOP + (TITLE if title else 0.0)) / height, hspace=GAP)


def plot_study(study: Any, rows: list[dict[str, Any]], path: Path,
               units: dict[str, str] | None = None) -> Path:
    """The metrics of a sweep's completed runs, one panel per metric: over the factor (one
    factor in a grid), a heat map (two), else a histogram with median and 99th percentile.
    ``units`` (factor variable -> unit) label the factor axes."""
    from .metrics import METRICS

    ok = [r for r in rows if r["status"] == "completed"]
    factors = [f.variable for f in study.factors]
    labels = {f: f"{f} [{(units or {}).get(f) or '-'}]" for f in factors}
    kind = ("line" if study.design == "grid" and len(factors) == 1 else
            "map" if study.design == "grid" and len(factors) == 2 else "histogram")
    n = len(study.metrics)
    columns = min(n, 3)
    fig, axes = plt.subplots((n + columns - 1) // columns, columns, squeeze=False,
                             figsize=(4.6 * columns, 3.6 * ((n + columns - 1) // columns)))
    tmp = path.with_name(path.stem + ".part.png")
    try:
        for ax, m in zip(axes.flat, study.metrics):
            unit = METRICS[m.metric].unit_with(m.options)
            label = f"{m.column} [{unit}]" if unit else m.column
            values = [(r, r[m.column]) for r in ok if isinstance(r.get(m.column), (int, float))]
            if kind == "line":
                _line_panel(ax, factors[0], labels[factors[0]], label, values)
            elif kind == "map":
                _map_panel(fig, ax, study.factors, [labels[f] for f in factors], label, values)
            else:
                _histogram_panel(ax, label, values)
            ax.set_title(m.column, fontsize="medium")
            if kind != "map":
                ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle(f"{study.name}: {len(ok)} of {len(rows)} runs completed"
                     + (f" ({study.description})" if study.description else ""),
                     fontsize="medium")
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(tmp, dpi=100)
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _line_panel(ax: Any, factor: str, factor_label: str, label: str, values: list) -> None:
    """A metric over the one factor of a grid."""
    pairs = sorted((r[factor], v) for r, v in values)
    ax.plot([p[0] for p in pairs], [p[1] for p in pairs], "o-")
    ax.set_xlabel(factor_label)
    ax.set_ylabel(label)


def _map_panel(fig: Any, ax: Any, factors: Any, factor_labels: list[str], label: str,
               values: list) -> None:
    """A metric as a heat map over the two factors of a grid."""
    xs = list(dict.fromkeys(factors[0].values))
    ys = list(dict.fromkeys(factors[1].values))
    grid = np.full((len(ys), len(xs)), np.nan)
    for r, v in values:
        grid[ys.index(r[factors[1].variable]), xs.index(r[factors[0].variable])] = v
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(xs)), [_tick(x) for x in xs])
    ax.set_yticks(range(len(ys)), [_tick(y) for y in ys])
    ax.set_xlabel(factor_labels[0])
    ax.set_ylabel(factor_labels[1])
    fig.colorbar(image, ax=ax, label=label)


def _tick(value: Any) -> str:
    """A factor value as a tick label: a number to 3 digits, a choice or Boolean as given."""
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
    return f"{value:.3g}" if numeric else str(value).lower()


def _histogram_panel(ax: Any, label: str, values: list) -> None:
    """A sampled design's metric: histogram with median and 99th percentile."""
    x = np.array([v for _, v in values], dtype=float)
    x = x[np.isfinite(x)]
    if len(x):
        ax.hist(x, bins=min(30, max(5, len(x) // 3)))
        for q, style in ((50, "--"), (99, ":")):
            ax.axvline(np.percentile(x, q), color="k", linestyle=style,
                       label=f"p{q} = {np.percentile(x, q):.4g}")
        ax.legend(fontsize="small")
    ax.set_xlabel(label)
    ax.set_ylabel("runs")
