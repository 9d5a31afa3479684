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
from typing import Callable

import numpy as np

from plant import PlantParameters
from plant.transforms import corner_positions

from .master import RunResult, simulate
from . import figures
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
    set_by: str = ""  # why the value follows from a chosen parameter ("": it tests physics)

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


@dataclass(frozen=True)
class Band:
    """One quantity of the paper's experiments: the run it is measured on, its name and
    unit, the paper's statement, the band it must lie in (an edge given as text is the
    value of that other quantity), how it is computed from the run and, for a value that
    holds because a parameter was chosen to give it, why (``set_by``)."""

    experiment: str
    name: str
    unit: str
    paper: str
    band: tuple[float | str, float | str]
    value: Callable[[RunResult], float]
    set_by: str = ""


P = PlantParameters()  # the experiments run the plant's defaults
HOLD_WINDOW = {"start": HOLD[0], "stop": HOLD[1]}
SENSOR_X = tuple(float(x) for x in np.unique(corner_positions(P)[:, 0]))  # m, on the vehicle

#: every quantity of the report, in its order (VI.A, Figs. 7-8; VI.B, Fig. 9)
BANDS: tuple[Band, ...] = (
    Band("z-step", "z step: first reaches 1 mm after", "s", "about 0.1 s", (0.05, 0.15),
         lambda r: metric.time_to_reach(r, variable="plant.z", start=0.2, target=1e-3)),
    Band("z-step", "z step: overshoot", "%", "~15 %", (5.0, 25.0),
         lambda r: 100 * metric.step_overshoot(r, variable="plant.z", start=0.2, target=1e-3)),
    Band("delta-step", "delta step: within 2 % of 1 mrad after", "s", "about 0.5 s", (0.3, 0.8),
         lambda r: metric.time_to_within(r, variable="plant.delta", start=0.2, target=1e-3,
                                         tolerance=0.02e-3)),
    Band("delta-step", "delta step: gap change per gap", "mm", "0.4 mm", (0.38, 0.42),
         lambda r: 1e3 * metric.gap_change(r)),
    Band("liftoff", "lift-off: at 3 mm (+-0.05 mm) after lev_on", "s",
         "stable levitation reached", (0.0, 1.0),
         lambda r: metric.gaps_settled_after(r, start=0.1, target=3e-3, tolerance=5e-5)),
    Band("liftoff", "lift-off: smallest gap after lev_on", "mm", "no rail contact",
         (1.0, math.inf), lambda r: 1e3 * metric.min_gap(r, start=0.1)),
    Band("feed-2m", "2 m move: final position (mean of the last second) - nearest 6 cm rest "
         "position", "cm", "x follows as desired", (-1.0, 1.0),
         lambda r: 100 * metric.final_position_error(r)),
    Band("feed-2m", "2 m move: target (nearest rest position to 2 m)", "m", "6 cm quantization",
         (1.98 - 1e-9, 1.98 + 1e-9), lambda r: r.column("controller.x_target")[-1],
         set_by="the 6 cm electrical period is the paper's; that the cogging keeps one stable "
         "rest position per period, not two, follows from the chosen rear-drive ratio s = 0.5 "
         "(any s below 0.67 gives it, src/plant/README.md)"),
    Band("feed-2m", "2 m move: peak deviation of z from z_ref", "mm",
         "deviations well inside the 3 mm gap", (0.0, 0.5),
         lambda r: 1e3 * metric.peak_deviation(r, variable="plant.z")),
    Band("feed-2m", "2 m move: peak z deviation near rail joints / elsewhere", "1",
         "z deviations at rail joints", (2.0, math.inf),
         lambda r: metric.joint_peak_ratio(r, variable="plant.z", first_joint=P.rail_joint_offset,
                                           joint_pitch=P.rail_joint_pitch, sensors=SENSOR_X)),
    Band("feed-2m", "2 m move: samples in rail or skid contact", "1", "operation not affected",
         (0, 0), metric.contact_samples),
    Band("feed-2m", "levitation power at standstill", "W", "~30 W", (27.0, 33.0),
         lambda r: metric.levitation_power_mean(r, stop=0.2),
         set_by="the static electronics are a parameter of 30 W (the paper's); the coils add "
         "their R i^2 of a fraction of a watt at the zero-power point"),
    Band("feed-2m", "levitation power: average during the move", "W", "43 W", (35.0, 55.0),
         lambda r: metric.moving_mean(r, variable="plant.P_lev")),
    Band("feed-2m", "levitation power: peak during the move", "W", "> 100 W, above the average",
         ("levitation power: average during the move", math.inf),
         lambda r: metric.moving_peak(r, variable="plant.P_lev")),
    Band("cruise-10", "10 m/s cruise: mean speed in the hold window", "m/s", "10 m/s",
         (9.8, 10.2), lambda r: metric.mean(r, variable="plant.v_x", **HOLD_WINDOW)),
    Band("cruise-10", "10 m/s cruise: thrust to hold the speed", "N", "50 N (eq. 24)",
         (45.0, 55.0), lambda r: metric.holding_thrust(r, mass=P.vehicle_mass, **HOLD_WINDOW),
         set_by="the drag at 10 m/s is the paper's 200 + 300 W of iron losses over the speed "
         "(parameters); the row checks the momentum balance of the run, not the drag's size"),
    Band("cruise-10", "10 m/s cruise: iron losses", "W", "200 + 300 W", (475.0, 525.0),
         lambda r: (metric.mean(r, variable="plant.P_fe_lev", **HOLD_WINDOW)
                    + metric.mean(r, variable="plant.P_fe_prop", **HOLD_WINDOW)),
         set_by="the iron losses at 10 m/s are parameters taken from the paper (200 W and "
         "300 W)"),
    Band("cruise-10", "10 m/s cruise: drive copper losses", "W", "~20 W", (10.0, 30.0),
         lambda r: metric.drive_copper_loss(r, **HOLD_WINDOW),
         set_by="the drives' phase resistance, 0.3 ohm, is chosen to give the paper's 20 W at "
         "50 N with equal currents in the four drives; a copper-optimal split (currents in "
         "proportion to the thrust constants, 1 : s) would lose (1 + s)^2 / (2 (1 + s^2)) = 0.9 "
         "of it, 18.3 W. The row checks that the commutation is ideal six-step at any Ts"),
    Band("cruise-10", "10 m/s cruise: total power", "W", "approx. 800 W", (700.0, 900.0),
         lambda r: metric.mean(r, variable="plant.P_total", **HOLD_WINDOW)),
    Band("suitcase", "suitcase: samples in rail or skid contact", "1", "stable under load",
         (0, 0), metric.contact_samples),
    Band("suitcase", "suitcase: largest corner offset of z, alpha, beta, delta 2 s after "
         "loading", "mm", "DOFs back to their references", (0.0, 0.02),
         lambda r: 1e3 * metric.corner_offset_peak(
             r, start=2.5, stop=3.0, lateral=P.magnet_spacing_lateral,
             longitudinal=P.magnet_spacing_longitudinal)),
    Band("suitcase", "suitcase: coil current while holding the gap (largest mean)", "A",
         "the coils carry the load", (0.5, math.inf),
         lambda r: metric.coil_current_mean(r, start=2.5, stop=3.0)),
    Band("suitcase", "suitcase, zero-power mode: largest mean coil current", "A",
         "coil current kept near zero at any load", (0.0, 0.05),
         lambda r: metric.coil_current_mean(r, start=5.0)),
)


def metrics_of(results: dict[str, RunResult], model: str) -> list[Metric]:
    """Every quantity of `BANDS` on one magnet model's runs."""
    values: dict[str, float] = {}
    out = []
    for b in BANDS:
        values[b.name] = float(b.value(results[b.experiment]))
        band = tuple(values[e] if isinstance(e, str) else e for e in b.band)
        out.append(Metric(b.name, b.unit, b.paper, (band[0], band[1]), values[b.name], model,
                          b.set_by))
    return out


def set_by_notes() -> str:
    """The notes' bullet on the rows that hold by a parameter choice, from `BANDS`."""
    rows = [f"  - *{b.name}*: {b.set_by}." for b in BANDS if b.set_by]
    return ("- **Rows that hold by a parameter choice.** A parameter was chosen (from the "
            "paper's figure, or to give it), so these rows check the co-simulation's "
            "bookkeeping, not the physics:\n" + "\n".join(rows))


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
  the swing it would be left with is below 0.15 mm (`rest_tolerance`). The last 1 cm count
  before the rest position has no edge, so there the controller knows where it is only from
  its model and the last edge's time; its feed filter therefore estimates the thrust constant
  and the cogging amplitude as well (a plant within +-5 % and +-20 % of the design model comes
  to rest within 1 mm: the `feed-robustness` study), and the last 2 cm are a constant
  deceleration, crossed in a fraction of a second. The well is about 1 % damped, so the swing
  left at the hand-over is what remains. The final position is the mean over the last second.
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
NOTES += set_by_notes() + "\n"


def table(metrics: list[Metric]) -> str:
    """Markdown table: quantity, paper, band, linear and nonlinear values, and whether the
    value tests physics or follows from a parameter chosen to give it (`set_by_notes`)."""
    rows = ["| quantity | paper | band | linear magnets | nonlinear magnets | holds by |",
            "|---|---|---|---|---|---|"]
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
        holds_by = "a parameter choice" if first.set_by else "physics"
        rows.append(f"| {name} | {first.paper} | {band} | " + " | ".join(cells)
                    + f" | {holds_by} |")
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


def metrics_of_all(results: dict[str, dict[str, RunResult]]) -> list[Metric]:
    return [m for model in MODELS for m in metrics_of(results[model], model)]


def write_report(out: Path, results: dict[str, dict[str, RunResult]]) -> list[Metric]:
    """Write the report of completed runs into ``out``: metrics.json, the figures and the
    page; the metrics."""
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    metrics = metrics_of_all(results)
    figures.steps(results, out / "fig7_steps.png")
    figures.move(results["linear"]["feed-2m"], out / "fig8_feed.png", out / "fig9_power.png")
    figures.losses(results["linear"]["cruise-10"], HOLD, out / "losses_10ms.png")
    figures.liftoff_suitcase(results["linear"], out / "liftoff_suitcase.png")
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
    return metrics


def make_report(out: Path, quiet: bool = False,
                runner: Callable[[str, str], RunResult] = run_experiment) -> int:
    """Run the experiments, write the report; 0 if every run completed, else 1."""
    out.mkdir(parents=True, exist_ok=True)
    results, failed = run_all(quiet, runner)
    if failed:
        (out / "FAILED.txt").write_text("\n".join(failed) + "\n")
        print("\n".join(failed))
        return 1
    write_report(out, results)
    if not quiet:
        print(f"report  {out / 'README.md'}\nmetrics {out / 'metrics.json'}")
    return 0
