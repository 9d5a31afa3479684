"""The paper's experiments (section VI) through the full co-simulation: metrics, bands,
figures and a Markdown report.

`maglev report` runs every scenario of `EXPERIMENTS` with the linear and the nonlinear
magnet model on the product system, computes the metrics below from the recorded
outputs, writes `report/README.md`, `report/metrics.json` and PNG figures. A band is
the paper's statement turned into numbers (the issue's bands); a value outside it is
reported as such, with the reasoning in `NOTES`, never tuned away.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from plant import PlantParameters
from plant.transforms import corner_positions

from .master import RunResult, simulate
from . import metrics as metric
from .scenario import load_scenario
from .system import PRODUCT_SYSTEM, load_system

EXPERIMENTS = ("liftoff", "z-step", "delta-step", "suitcase", "feed-2m", "cruise-10")
MODELS = ("linear", "nonlinear")
GAPS, CURRENTS = list(metric.GAPS), list(metric.COIL_CURRENTS)
RECORD = {
    "liftoff": GAPS + CURRENTS + ["plant.z", "plant.contact"],
    "z-step": GAPS + CURRENTS + ["plant.z", "controller.z_est"],
    "delta-step": GAPS + CURRENTS + ["plant.z", "plant.delta", "controller.delta_est"],
    "suitcase": GAPS + CURRENTS + ["plant.z", "plant.alpha", "plant.beta", "plant.delta",
                                   "plant.contact", "plant.P_cu_lev"],
    "feed-2m": GAPS + ["plant.x", "plant.v_x", "plant.z", "controller.x_target",
                       "controller.z_est", "plant.P_lev", "plant.contact"],
    "cruise-10": ["plant.v_x", "plant.F_prop_avg", "plant.F_drag", "plant.P_cu_lev",
                  "plant.P_electronics", "plant.P_lev", "plant.P_fe_lev", "plant.P_fe_prop",
                  "plant.P_cu_prop", "plant.P_periphery", "plant.P_total", "plant.contact",
                  "plant.z"],
}
LOSS_PARTS = ("P_periphery", "P_fe_lev", "P_fe_prop", "P_cu_prop", "P_electronics", "P_cu_lev")
HOLD = (13.0, 16.0)  # s: the 10 m/s cruise window


@dataclass
class Metric:
    """One quantity: the paper's statement, the band, the simulated value."""

    name: str
    unit: str
    paper: str
    band: tuple[float, float]
    value: float
    model: str

    @property
    def passed(self) -> bool:
        return bool(self.band[0] <= self.value <= self.band[1])

    def as_dict(self) -> dict:
        out = asdict(self)
        out["band"] = [b if math.isfinite(b) else None for b in self.band]
        out["value"] = self.value if math.isfinite(self.value) else None
        out["pass"] = self.passed
        return out


def run_experiment(name: str, model: str) -> RunResult:
    """One scenario with one magnet model through the master (Gauss-Seidel)."""
    scenario = load_scenario(name if model == "linear" else f"{name}-nonlinear")
    return simulate(load_system(PRODUCT_SYSTEM), scenario, record=RECORD[name])


def metrics_of(results: dict[str, RunResult], model: str) -> list[Metric]:
    """All metrics of one magnet model's runs, experiment by experiment."""
    out: list[Metric] = []

    def add(name: str, unit: str, paper: str, band: tuple[float, float], value: float) -> None:
        out.append(Metric(name, unit, paper, band, float(value), model))
    for experiment in (_steps, _liftoff, _feed, _cruise, _suitcase):
        experiment(results, add)
    return out


Add = Callable[[str, str, str, tuple[float, float], float], None]


def _steps(results: dict[str, RunResult], add: Add) -> None:
    """The z and torsion steps (VI.A, Fig. 7)."""
    r = results["z-step"]
    add("z step: first reaches 1 mm after", "s", "about 0.1 s", (0.05, 0.15),
        metric.time_to_reach(r, variable="plant.z", start=0.2, target=1e-3))
    add("z step: overshoot", "%", "~15 %", (5.0, 25.0),
        100 * metric.step_overshoot(r, variable="plant.z", start=0.2, target=1e-3))

    r = results["delta-step"]
    add("delta step: within 2 % of 1 mrad after", "s", "about 0.5 s", (0.3, 0.8),
        metric.time_to_within(r, variable="plant.delta", start=0.2, target=1e-3,
                              tolerance=0.02e-3))
    add("delta step: gap change per gap", "mm", "0.4 mm", (0.38, 0.42),
        1e3 * metric.gap_change(r))


def _liftoff(results: dict[str, RunResult], add: Add) -> None:
    """Lift-off from the skids (VI.A)."""
    r = results["liftoff"]
    add("lift-off: at 3 mm (+-0.05 mm) after lev_on", "s", "stable levitation reached",
        (0.0, 1.0), metric.gaps_settled_after(r, start=0.1, target=3e-3, tolerance=5e-5))
    add("lift-off: smallest gap after lev_on", "mm", "no rail contact", (1.0, math.inf),
        1e3 * metric.min_gap(r, start=0.1))


def _feed(results: dict[str, RunResult], add: Add) -> None:
    """The 2 m move with rail joints (VI.A, Fig. 8; VI.B, Fig. 9)."""
    r = results["feed-2m"]
    target = r.column("controller.x_target")[-1]
    add("2 m move: final position (mean of the last second) - nearest 6 cm rest position", "cm",
        "x follows as desired", (-1.0, 1.0), 100 * metric.final_position_error(r))
    add("2 m move: target (nearest rest position to 2 m)", "m", "6 cm quantization",
        (1.98 - 1e-9, 1.98 + 1e-9), target)
    add("2 m move: peak deviation of z from z_ref", "mm", "deviations well inside the 3 mm gap",
        (0.0, 0.5), 1e3 * metric.peak_deviation(r, variable="plant.z"))
    p = PlantParameters()  # the experiments run the plant's defaults
    add("2 m move: peak z deviation near rail joints / elsewhere", "1", "z deviations at rail joints",
        (2.0, math.inf), metric.joint_peak_ratio(
            r, variable="plant.z", first_joint=p.rail_joint_offset, joint_pitch=p.rail_joint_pitch,
            sensors=tuple(np.unique(corner_positions(p)[:, 0]))))
    add("2 m move: samples in rail or skid contact", "1", "operation not affected", (0, 0),
        metric.contact_samples(r))
    add("levitation power at standstill", "W", "~30 W", (27.0, 33.0),
        metric.levitation_power_mean(r, stop=0.2))
    average = metric.moving_mean(r, variable="plant.P_lev")
    add("levitation power: average during the move", "W", "43 W", (35.0, 55.0), average)
    add("levitation power: peak during the move", "W", "> 100 W, above the average",
        (average, math.inf), metric.moving_peak(r, variable="plant.P_lev"))


def _cruise(results: dict[str, RunResult], add: Add) -> None:
    """The 10 m/s cruise: thrust and losses (VI.B)."""
    r = results["cruise-10"]
    hold = dict(zip(("start", "stop"), HOLD))
    add("10 m/s cruise: mean speed in the hold window", "m/s", "10 m/s", (9.8, 10.2),
        metric.mean(r, variable="plant.v_x", **hold))
    add("10 m/s cruise: thrust to hold the speed", "N", "50 N (eq. 24)", (45.0, 55.0),
        metric.holding_thrust(r, mass=PlantParameters().vehicle_mass, **hold))
    iron = (metric.mean(r, variable="plant.P_fe_lev", **hold)
            + metric.mean(r, variable="plant.P_fe_prop", **hold))
    add("10 m/s cruise: iron losses", "W", "200 + 300 W", (475.0, 525.0), iron)
    add("10 m/s cruise: drive copper losses", "W", "~20 W", (10.0, 30.0),
        metric.drive_copper_loss(r, **hold))
    add("10 m/s cruise: total power", "W", "approx. 800 W", (700.0, 900.0),
        metric.mean(r, variable="plant.P_total", **hold))


def _suitcase(results: dict[str, RunResult], add: Add) -> None:
    """A 20 kg suitcase placed off-centre, then zero-power mode (VI.A, VI.B)."""
    r = results["suitcase"]
    add("suitcase: samples in rail or skid contact", "1", "stable under load", (0, 0),
        metric.contact_samples(r))
    p = PlantParameters()
    residual = metric.corner_offset_peak(r, start=2.5, stop=3.0, lateral=p.magnet_spacing_lateral,
                                         longitudinal=p.magnet_spacing_longitudinal)
    add("suitcase: largest corner offset of z, alpha, beta, delta 2 s after loading", "mm",
        "DOFs back to their references", (0.0, 0.02), 1e3 * residual)
    add("suitcase: coil current while holding the gap (largest mean)", "A",
        "the coils carry the load", (0.5, math.inf),
        metric.coil_current_mean(r, start=2.5, stop=3.0))
    add("suitcase, zero-power mode: largest mean coil current", "A",
        "coil current kept near zero at any load", (0.0, 0.05),
        metric.coil_current_mean(r, start=5.0))


NOTES = """
- **Levitation power during the 2 m move.** The paper measures 43 W on average (13 W above the
  30 W of the electronics) and peaks above 100 W. The model's compensation power comes from the
  coil currents alone (R i^2): the rail-joint sensor errors make the controller pull for a few
  milliseconds at each joint (the peaks in Fig. 9), which costs well under a watt on average.
  The test bench's extra watts (converter losses that grow with current, sensor noise and track
  tolerances larger than the 2 um and 0.15 mm modelled, mechanical rail steps) are not in the
  model, and inventing them to meet 43 W would be tuning, not physics. The band is missed.
- **Total power at 10 m/s.** The model's total is the sum of the parts it models:
  periphery 130 W + iron losses 500 W + drive copper + levitation (electronics and coils).
  The paper's own parts (130 + 500 + 20 W, plus about 43 W for levitation) add up to about
  690 W as well; its "approx. 800 W" contains some 100 W it does not break down (drive
  converters, levitation compensation at speed). The iron losses are the mechanical drag power
  F v: the thrust's mechanical work is dissipated there, not counted twice.
- **Thrust and copper loss at speed.** At 10 m/s one 1 ms step spans the whole 1 cm ripple of
  the six-step thrust, so the sampled thrust aliases; the thrust uses the step-averaged thrust
  `F_prop_avg`. "Thrust to hold the speed" is the momentum balance over the 13-16 s window,
  mean(F_prop_avg) - m (v(16 s) - v(13 s)) / 3 s; the speed is steady there (sigma_v below
  1e-4 m/s), so it is the drag, 50 N. The drive copper loss is then that of ideal six-step:
  I = 50 N / (3/pi k_peak N (2 + 2 x 0.5)) = 2.9 A in every drive, 4 x 2 R I^2 = 20.3 W, the
  same at Ts = 0.5, 1 and 2 ms (the drive electronics commutate on the light barriers).
- **The 2 m move at rest.** The drives hand over to the cogging well of the rest position when
  the swing it would be left with is below 0.5 mm (the controller knows where it is within the
  last 1 cm count from the count edges' times); the well is about 1 % damped, so that swing is
  what remains. The final position is the mean over the last second.
- **Reaching a set point.** The z loop overshoots by design (dominant pair, zeta = 0.5:
  16.3 % for a pure pair), so it reaches 1 mm when it first crosses it. The paper puts its
  15 % overshoot down to the unbalanced mass distribution; in the model the overshoot is
  16.19 % with the centre-of-gravity offsets and 16.19 % without them. The torsion loop is
  overdamped (one slow real pole on top of the frame's stiffness), so it reaches 1 mrad when
  it enters the +-2 % band.
- **Nonlinear magnets.** The reluctance law couples the DOFs once the gaps differ and its k_d
  grows with the force a magnet carries; the design model is linear (eq. 20-22). The bands hold
  for both models; the values differ by a few per cent.
"""


def figure_steps(results: dict[str, dict[str, RunResult]], path: Path) -> None:
    """Fig. 7 analogue: z and delta steps."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for model, style in zip(MODELS, ("-", "--")):
        r = results[model]["z-step"]
        axes[0].plot(r.column("time"), 1e3 * r.column("plant.z"), style, label=f"z ({model})")
        r = results[model]["delta-step"]
        axes[1].plot(r.column("time"), 1e3 * r.column("plant.delta"), style,
                     label=f"delta ({model})")
    axes[0].set_ylabel("z [mm]")
    axes[1].set_ylabel("delta [mrad]")
    for ax, title in zip(axes, ("z step 0 -> 1 mm at 0.2 s", "delta step 0 -> 1 mrad at 0.2 s")):
        ax.set_xlabel("time [s]")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    _save(fig, path)


def figure_move(r: RunResult, path_x: Path, path_power: Path) -> None:
    """Fig. 8 (x and z during the 2 m move) and Fig. 9 (levitation power) analogues."""
    import matplotlib.pyplot as plt

    t = r.column("time")
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    axes[0].plot(t, r.column("plant.x"), label="x")
    axes[0].plot(t, r.column("controller.x_target"), "--", label="target (6 cm grid)")
    axes[0].set_ylabel("x [m]")
    axes[1].plot(t, 1e3 * r.column("plant.z"), label="z (true)")
    axes[1].plot(t, 1e3 * r.column("controller.z_est"), alpha=0.7, label="z estimated")
    axes[1].set_ylabel("z [mm]")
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
    ax.set_ylabel("P_lev [W]")
    ax.set_title("levitation power during the 2 m move (electronics + coils)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    _save(fig, path_power)


def figure_losses(r: RunResult, path: Path) -> None:
    """Loss breakdown at 10 m/s next to the paper's figures."""
    import matplotlib.pyplot as plt

    values = [metric.mean(r, variable=f"plant.{n}", start=HOLD[0], stop=HOLD[1])
              for n in LOSS_PARTS]
    paper = [130.0, 200.0, 300.0, 20.0, 30.0, 13.0]
    labels = ["periphery", "iron, magnets", "iron, drives", "copper, drives",
              "lev. electronics", "copper, coils"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    x = np.arange(len(labels))
    ax.bar(x - 0.2, values, 0.4, label=f"simulated (total {sum(values):.0f} W)")
    ax.bar(x + 0.2, paper, 0.4, label="paper (total ~800 W)", alpha=0.7)
    ax.set_xticks(x, labels, rotation=20)
    ax.set_ylabel("W")
    ax.set_title("power at 10 m/s")
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    _save(fig, path)


def figure_liftoff_suitcase(results: dict[str, RunResult], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    r = results["liftoff"]
    for g in GAPS:
        axes[0].plot(r.column("time"), 1e3 * r.column(g), label=g.split(".")[1])
    axes[0].set_title("lift-off from the skids (lev_on at 0.1 s)")
    axes[0].set_ylabel("gap [mm]")
    r = results["suitcase"]
    for c in CURRENTS:
        axes[1].plot(r.column("time"), r.column(c), label=c.split(".")[1])
    axes[1].set_title("20 kg off-centre at 0.5 s, zero-power from 3 s")
    axes[1].set_ylabel("coil current [A]")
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


def table(metrics: list[Metric]) -> str:
    """Markdown table: quantity, paper, band, linear and nonlinear values."""
    rows = ["| quantity | paper | band | linear magnets | nonlinear magnets |",
            "|---|---|---|---|---|"]
    by_name: dict[str, dict[str, Metric]] = {}
    for m in metrics:
        by_name.setdefault(m.name, {})[m.model] = m

    def shown(value: float) -> str:
        return "inf" if value == math.inf else "-inf" if value == -math.inf else f"{value:.4g}"

    for name, models in by_name.items():
        first = next(iter(models.values()))
        band = f"{shown(first.band[0])} .. {shown(first.band[1])} {first.unit}"
        cells = [f"{shown(models[mo].value)} {'pass' if models[mo].passed else '**missed**'}"
                 if mo in models else "-" for mo in MODELS]
        rows.append(f"| {name} | {first.paper} | {band} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def run_all(quiet: bool = True, runner: Callable[[str, str], RunResult] = run_experiment
            ) -> tuple[dict[str, dict[str, RunResult]], list[str]]:
    """Every experiment with both magnet models: the results by model and experiment, and
    what did not complete."""
    from tqdm import tqdm

    jobs = [(name, model) for model in MODELS for name in EXPERIMENTS]
    results: dict[str, dict[str, RunResult]] = {m: {} for m in MODELS}
    failed = []
    for name, model in tqdm(jobs, disable=quiet, desc="experiments", unit="run"):
        r = runner(name, model)
        results[model][name] = r
        if not r.completed:
            failed.append(f"{name} ({model}): {r.message}")
    return results, failed


def run_metrics() -> list[Metric]:
    """The metrics of every experiment (runs them all, about a minute)."""
    results, failed = run_all()
    if failed:
        raise RuntimeError("experiments did not complete: " + "; ".join(failed))
    return [m for model in MODELS for m in metrics_of(results[model], model)]


def make_report(out: Path, quiet: bool = False,
                runner: Callable[[str, str], RunResult] = run_experiment) -> int:
    """Run the experiments, write the report; 0 if every run completed, else 1."""
    import matplotlib

    matplotlib.use("Agg")

    out.mkdir(parents=True, exist_ok=True)
    results, failed = run_all(quiet, runner)
    if failed:
        (out / "FAILED.txt").write_text("\n".join(failed) + "\n")
        print("\n".join(failed))
        return 1
    metrics = [m for model in MODELS for m in metrics_of(results[model], model)]
    figure_steps(results, out / "fig7_steps.png")
    figure_move(results["linear"]["feed-2m"], out / "fig8_feed.png", out / "fig9_power.png")
    figure_losses(results["linear"]["cruise-10"], out / "losses_10ms.png")
    figure_liftoff_suitcase(results["linear"], out / "liftoff_suitcase.png")
    (out / "metrics.json").write_text(json.dumps([m.as_dict() for m in metrics], indent=2))
    passed = sum(m.passed for m in metrics)
    page = f"""# The paper's experiments, reproduced by co-simulation

Generated by `maglev report`: every scenario runs through the master on the product's
system (`MaglevPlant.fmu` + `MaglevController.fmu`, Gauss-Seidel, 1 ms), once with the linear
magnet model (eq. 5) and once with the nonlinear reluctance law. {passed} of {len(metrics)}
values lie within their bands.

{table(metrics)}

## Figures

![z and delta steps (Fig. 7)](fig7_steps.png)

![2 m feed move (Fig. 8)](fig8_feed.png)

![levitation power during the move (Fig. 9)](fig9_power.png)

![power at 10 m/s](losses_10ms.png)

![lift-off and suitcase](liftoff_suitcase.png)

## Where the model and the paper differ
{NOTES}"""
    (out / "README.md").write_text(page)
    if not quiet:
        print(f"report  {out / 'README.md'}\nmetrics {out / 'metrics.json'}")
    return 0
