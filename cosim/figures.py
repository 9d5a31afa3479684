"""The report's figures (the paper's Figs. 7-9 and two more), drawn from completed runs."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as metric
from .master import RunResult

LOSS_PARTS = ("P_periphery", "P_fe_lev", "P_fe_prop", "P_cu_prop", "P_electronics", "P_cu_lev")
#: line styles of traces that share an axis (the four gaps, the coil currents), in turn
STYLES = ("-", "--", ":", "-.")


def steps(results: dict[str, dict[str, RunResult]], path: Path) -> None:
    """Fig. 7 analogue: z and delta steps (``results`` by magnet model, in legend order)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for (model, runs), style in zip(results.items(), ("-", "--")):
        r = runs["z-step"]
        axes[0].plot(r.column("time"), 1e3 * r.column("plant.z"), style, label=f"z ({model})")
        r = runs["delta-step"]
        axes[1].plot(r.column("time"), 1e3 * r.column("plant.delta"), style,
                     label=f"delta ({model})")
    axes[0].set_ylabel("z: vertical position [mm]")
    axes[1].set_ylabel("delta: torsion angle [mrad]")
    for ax, title in zip(axes, ("z step 0 -> 1 mm at 0.2 s", "delta step 0 -> 1 mrad at 0.2 s")):
        ax.set_xlabel("time [s]")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    _save(fig, path)


def move(r: RunResult, path_x: Path, path_power: Path) -> None:
    """Fig. 8 (x and z during the 2 m move) and Fig. 9 (levitation power) analogues."""
    import matplotlib.pyplot as plt

    t = r.column("time")
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    axes[0].plot(t, r.column("plant.x"), label="x")
    axes[0].plot(t, r.column("controller.x_target"), "--", label="target (6 cm grid)")
    axes[0].set_ylabel("x: feed position [m]")
    axes[1].plot(t, 1e3 * r.column("plant.z"), label="z (true)")
    axes[1].plot(t, 1e3 * r.column("controller.z_est"), alpha=0.7, label="z estimated")
    axes[1].set_ylabel("z: vertical position [mm]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    axes[0].set_title("2 m feed move: (a) feed x, (b) z with rail-joint sensor errors")
    _save(fig, path_x)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    p = r.column("plant.P_lev")
    moving = np.abs(r.column("plant.v_x")) > 0.05
    ax.plot(t, p, label="levitation input power")
    ax.axhline(p[moving].mean(), color="k", linestyle="--", label="average while moving")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("P_lev: levitation power [W]")
    ax.set_title("levitation power during the 2 m move (electronics + coils)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    _save(fig, path_power)


def losses(r: RunResult, hold: tuple[float, float], path: Path) -> None:
    """Loss breakdown at 10 m/s next to the paper's figures."""
    import matplotlib.pyplot as plt

    values = [metric.mean(r, variable=f"plant.{n}", start=hold[0], stop=hold[1])
              for n in LOSS_PARTS]
    paper = [130.0, 200.0, 300.0, 20.0, 30.0, 13.0]
    labels = ["periphery", "iron, magnets", "iron, drives", "copper, drives",
              "lev. electronics", "copper, coils"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(len(labels))
    ax.bar(x - 0.2, values, 0.4, label=f"simulated (total {sum(values):.0f} W)")
    ax.bar(x + 0.2, paper, 0.4, label="paper (total ~800 W)", alpha=0.7)
    ax.set_xticks(x, labels, rotation=20)
    ax.set_ylabel("power [W]")
    ax.set_title("power at 10 m/s")
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    _save(fig, path)


def liftoff_suitcase(results: dict[str, RunResult], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    r = results["liftoff"]
    for g, style in zip(metric.GAPS, STYLES):
        axes[0].plot(r.column("time"), 1e3 * r.column(g), style, label=g.split(".")[1])
    axes[0].set_title("lift-off from the skids (lev_on at 0.1 s)")
    axes[0].set_ylabel("d: air gap [mm]")
    r = results["suitcase"]
    for c, style in zip(metric.COIL_CURRENTS, STYLES):
        axes[1].plot(r.column("time"), r.column(c), style, label=c.split(".")[1])
    axes[1].set_title("20 kg off-centre at 0.5 s, zero-power from 3 s")
    axes[1].set_ylabel("i_meas: coil current [A]")
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    _save(fig, path)


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
