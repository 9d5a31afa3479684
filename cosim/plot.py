"""A PNG of chosen result variables: one axis per unit, labelled with it."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .results import LoadedResult  # noqa: E402

#: units shown in a handier scale
SCALES = {"m": (1e3, "mm"), "rad": (1e3, "mrad")}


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


def _draw(result: LoadedResult, groups: dict[str, list[str]], axes: Any, title: str,
          fig: Any) -> None:
    t = result["time"]
    for ax, names in zip(axes[:, 0], groups.values()):
        unit = result.units.get(names[0], "")
        scale, shown = SCALES.get(unit, (1.0, unit))
        for name in names:
            ax.plot(t, result[name] * scale, label=name, linewidth=1.0)
        ax.set_ylabel(f"[{shown}]" if shown else "[-]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
