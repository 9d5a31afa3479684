"""`maglev margins` and `cosim.measure_loops`: every declared loop of a scenario measured
(`cosim.loops`), set beside its design model (`cosim.design`) where the controller is
ours, and written as a table (CSV), a JSON document and plots.

- Predicted: the loop gain and plant of the design model at the controller parameters of
  the run (the scenario's and the overrides'; one sample more of the master's delay on a
  Jacobi master). Parameters that give no design leave the prediction out, with why
  (``design_note``); the measurement is kept.
- Deviations of the measured plant from the design model, dB and deg, over the lines
  where the plant's coherence is at least `MIN_COHERENCE`.
- Linearity, when asked for: the loop measured again at half the amplitude; the largest
  change of L over the lines clear of noise in both runs (`LINEARITY_COHERENCE`) and the
  change of the margins.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .errors import UsageError
from .loops import (MIN_COHERENCE, LoopFile, LoopMeasurement, LoopRunError, excited_run,
                    linear_run, load_loops, loop_file_of)
from .margins import Margins

#: our controller, whose design model `cosim.design` knows
OUR_CONTROLLER = "MaglevController"
#: the largest change of L between two amplitudes that counts as linear (dB, deg), over
#: the lines where both runs' coherence is at least `LINEARITY_COHERENCE` (where noise
#: changes L by less than that: at a coherence of 0.99 the noise is a tenth of a line's
#: response in each period)
LINEAR_CHANGE = (0.5, 3.0)
LINEARITY_COHERENCE = 0.99
#: the margins in a table row, a study's `loop_margin` metric (and with "predicted_")
QUANTITIES = ("crossover_hz", "phase_margin_deg", "lower_gain_margin_db",
              "upper_gain_margin_db", "delay_margin_s", "modulus_margin")


@dataclass
class LoopResult:
    """One loop: measured, and predicted where the design is known."""

    measured: LoopMeasurement
    predicted: Margins | None = None
    predicted_loop: np.ndarray | None = None  # the design's L at the measured lines
    design_plant: np.ndarray | None = None  # the design model's plant at those lines
    deviation: dict[str, float] = field(default_factory=dict)  # plant vs design
    linearity: dict[str, float] = field(default_factory=dict)  # change at half amplitude
    design_note: str = ""  # why there is no prediction, if the design failed

    @property
    def name(self) -> str:
        return self.measured.spec.name


@dataclass
class LoopAnalysis:
    """The loops measured, in the order asked for; ``status`` "completed", else
    "failed" or "interrupted" with ``message`` saying why (the loops before are kept)."""

    scenario: str
    loops: list[LoopResult]
    metadata: dict[str, Any]
    status: str = "completed"
    message: str = ""

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    def table(self) -> list[dict[str, Any]]:
        """One row per loop: measured and predicted margins, checks."""
        return [_row(result) for result in self.loops]

    def margin(self, loop: str, quantity: str) -> float:
        """One of `QUANTITIES` of ``loop``, measured, or with "predicted_" the design's;
        `MetricError` if the loop was not measured or did not stay linear."""
        from .metrics import MetricError

        result = next((r for r in self.loops if r.name == loop), None)
        if result is None:
            raise MetricError(f"loop {loop} was not measured")
        if result.measured.checks:
            raise MetricError(f"loop {loop} is not linear here (unstable or too close): "
                              f"{'; '.join(result.measured.checks)}")
        predicted = quantity.startswith("predicted_")
        margins = result.predicted if predicted else result.measured.margins
        if margins is None:
            raise MetricError(f"loop {loop} has no design model to predict its margins")
        value = float(getattr(margins, quantity.removeprefix("predicted_")))
        if math.isnan(value):
            f = result.measured.frequency_hz[result.measured.trusted]
            raise MetricError(f"loop {loop}: no {quantity} (no such crossing on the "
                              f"{'design' if predicted else 'coherent'} lines, "
                              f"{f.min():.3g}-{f.max():.3g} Hz measured)")
        return value


def _row(result: LoopResult) -> dict[str, Any]:
    m, trusted = result.measured, result.measured.trusted
    row: dict[str, Any] = {"loop": result.name}
    for prefix, margin in (("measured", m.margins), ("predicted", result.predicted)):
        values = margin.as_dict() if margin is not None else {}
        for key in QUANTITIES:
            row[f"{prefix}_{key}"] = values.get(key, math.nan)
    row.update(trusted_from_hz=float(m.frequency_hz[trusted].min()),
               trusted_to_hz=float(m.frequency_hz[trusted].max()),
               plant_deviation_db=result.deviation.get("max_db", math.nan),
               plant_deviation_deg=result.deviation.get("max_deg", math.nan),
               plant_deviation_sigmas=result.deviation.get("sigmas", math.nan),
               amplitude_scale=m.amplitude_scale, linear="yes" if not m.checks else "no",
               checks="; ".join(m.checks), design_note=result.design_note)
    return row


def _zero_power(component: str, scenario: Any) -> bool:
    """Whether the controller holds zero-power mode when the excitation starts: its
    ``zero_power`` input as the scenario sets it (a table's value at the stop time)."""
    name = f"{component}.zero_power"
    table = next((t for t in scenario.inputs if t.variable == name), None)
    value = table.at(scenario.stop_time) if table is not None else scenario.parameters.get(name)
    return str(value).lower() in ("true", "1", "1.0")


def _predict(result: LoopResult, scenario: Any, overrides: Mapping[str, Any],
             algorithm: str) -> None:
    """The design's margins, loop and plant at the measured lines, and the deviation."""
    m = result.measured
    component = m.spec.design
    if component is None or m.metadata["fmus"].get(component, {}).get("model") != OUR_CONTROLLER:
        return
    from .design import LoopDesignError, design_loops, scenario_values

    run = dataclasses.replace(scenario, parameters={**scenario.parameters, **overrides})
    try:
        designs = design_loops(scenario_values(run),
                               master_delay=1 if algorithm == "jacobi" else 0,
                               mode="zero_power" if _zero_power(component, run) else "gap")
    except LoopDesignError as error:
        result.design_note = str(error)
        return
    design = designs.get(m.spec.name)
    if design is None:
        return
    result.predicted = design.predicted
    result.predicted_loop = design.response(m.frequency_hz)
    if m.plant is not None and m.plant_coherence is not None and m.plant_error is not None:
        result.design_plant = design.plant_response(m.frequency_hz)
        result.deviation = deviation(m.frequency_hz, m.plant, result.design_plant,
                                     m.plant_coherence, m.plant_error)


def deviation(frequency_hz: np.ndarray, measured: np.ndarray, model: np.ndarray,
              coherence: np.ndarray, error: np.ndarray) -> dict[str, float]:
    """How far the measured plant lies from the model: the largest deviation (dB, deg)
    over the lines with a coherence of at least `MIN_COHERENCE` (``from_hz`` to
    ``to_hz``), over those clear of noise (`LINEARITY_COHERENCE`: ``clear_*``), and in
    standard errors of the measurement (``sigmas``: noise alone keeps it near 3)."""
    out: dict[str, float] = {}
    for prefix, level in (("", MIN_COHERENCE), ("clear_", LINEARITY_COHERENCE)):
        good = coherence >= level
        if not good.any():
            continue
        ratio = measured[good] / model[good]
        out.update({f"{prefix}max_db": float(np.abs(20 * np.log10(np.abs(ratio))).max()),
                    f"{prefix}max_deg": float(np.abs(np.degrees(np.angle(ratio))).max()),
                    f"{prefix}from_hz": float(frequency_hz[good].min()),
                    f"{prefix}to_hz": float(frequency_hz[good].max())})
        if not prefix:
            out["sigmas"] = float((np.abs(ratio - 1) / error[good]).max())
    return out


def _linearity(result: LoopResult, half: LoopMeasurement) -> None:
    m = result.measured
    both = np.minimum(m.loop_coherence, half.loop_coherence) >= LINEARITY_COHERENCE
    ratio = m.loop[both] / half.loop[both]
    if not len(ratio):
        m.checks.append(f"no line reaches a coherence of {LINEARITY_COHERENCE} at half the "
                        f"amplitude: linearity not shown")
        return
    change = {"max_db": float(np.abs(20 * np.log10(np.abs(ratio))).max()),
              "max_deg": float(np.abs(np.degrees(np.angle(ratio))).max()),
              "from_hz": float(m.frequency_hz[both].min()),
              "to_hz": float(m.frequency_hz[both].max()),
              **{f"{key}_change": float(getattr(m.margins, key) - getattr(half.margins, key))
                 for key in QUANTITIES}}
    result.linearity = change
    if change["max_db"] > LINEAR_CHANGE[0] or change["max_deg"] > LINEAR_CHANGE[1]:
        m.checks.append(f"L changed by {change['max_db']:.2g} dB, {change['max_deg']:.2g} deg "
                        f"at half the amplitude")


def analyse(scenario: Any, *, loops: Iterable[str] | None = None,
            loop_file: str | Path | LoopFile | None = None,
            parameters: Mapping[str, Any] | None = None, system: Any = None,
            linearity: bool = False) -> LoopAnalysis:
    """Measure the loops (all of the loop file's, or those named) of ``scenario`` (a
    `cosim.scenario.Scenario`) on ``system`` (a `SystemSpec`, default the scenario's);
    the loop file by default the system's (`cosim.loops.loop_file_of`)."""
    from .system import PRODUCT_SYSTEM, load_system

    system = system if system is not None else load_system(scenario.system or PRODUCT_SYSTEM)
    spec_file = (loop_file if isinstance(loop_file, LoopFile)
                 else load_loops(loop_file or loop_file_of(system)))
    names = list(loops) if loops is not None else list(spec_file.loops)
    unknown = [n for n in names if n not in spec_file.loops]
    if unknown or not names:
        raise UsageError(f"no loop {', '.join(map(repr, unknown)) or 'named'} in "
                         f"{spec_file.path}; its loops: {', '.join(spec_file.loops)}")
    overrides = dict(parameters or {})
    analysis = LoopAnalysis(scenario.name, [], {
        "scenario": scenario.name, "scenario_file": str(scenario.path),
        "algorithm": scenario.algorithm, "step": scenario.step, "overrides": overrides,
        "loop_file": str(spec_file.path), "periods": spec_file.periods,
        "transient_periods": spec_file.transient_periods,
        "excitation_start": scenario.stop_time, "min_coherence": MIN_COHERENCE})
    try:
        for name in names:
            spec = spec_file.loops[name]
            result = LoopResult(linear_run(system, scenario, spec, spec_file, overrides))
            _predict(result, scenario, overrides, scenario.algorithm)
            if linearity:
                half = 0.5 * result.measured.amplitude_scale
                _linearity(result, excited_run(system, scenario, spec, spec_file, overrides,
                                               half))
            analysis.loops.append(result)
            analysis.metadata["fmus"] = result.measured.metadata.get("fmus")
    except LoopRunError as error:
        analysis.status = "interrupted" if error.interrupted else "failed"
        analysis.message = str(error)
    return analysis


def _finite(value: Any) -> Any:
    """JSON without NaN: nan and inf as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _response_rows(result: LoopResult) -> list[dict[str, Any]]:
    m = result.measured
    columns: dict[str, np.ndarray | None] = {
        "loop": m.loop, "predicted_loop": result.predicted_loop, "plant": m.plant,
        "design_plant": result.design_plant}
    rows = []
    for k, f in enumerate(m.frequency_hz):
        row: dict[str, Any] = {"loop_name": result.name, "frequency_hz": float(f),
                               "loop_coherence": float(m.loop_coherence[k])}
        for name, values in columns.items():
            row[f"{name}_db"] = (float(20 * np.log10(abs(values[k]))) if values is not None
                                 else math.nan)
            row[f"{name}_deg"] = (float(np.degrees(np.angle(values[k]))) if values is not None
                                  else math.nan)
        row["plant_coherence"] = (float(m.plant_coherence[k]) if m.plant_coherence is not None
                                  else math.nan)
        rows.append(row)
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
                         for row in rows)


def write(analysis: LoopAnalysis, folder: Path) -> list[Path]:
    """margins.csv (one row per loop), response.csv (one row per loop and line) and
    margins.json (both, the deviations, the checks and the runs' metadata) in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    table = analysis.table()
    if not table:
        return []
    responses = [row for result in analysis.loops for row in _response_rows(result)]
    _write_csv(folder / "margins.csv", table)
    _write_csv(folder / "response.csv", responses)
    document = {"scenario": analysis.scenario, "status": analysis.status,
                "message": analysis.message, "loops": table,
                "details": {r.name: {"measured": r.measured.margins.as_dict(),
                                     "predicted": (r.predicted.as_dict() if r.predicted
                                                   else None),
                                     "plant_deviation": r.deviation,
                                     "linearity": r.linearity,
                                     "peak_command": r.measured.peak_command,
                                     "peak_output": r.measured.peak_output,
                                     "spec": dataclasses.asdict(r.measured.spec)}
                            for r in analysis.loops},
                "metadata": analysis.metadata}
    (folder / "margins.json").write_text(json.dumps(_finite(document), indent=1,
                                                    allow_nan=False))
    return [folder / name for name in ("margins.csv", "response.csv", "margins.json")]

