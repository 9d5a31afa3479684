"""Loop analysis through the co-simulation: each declared loop excited at its summing
point (`cosim.excitation`), its loop gain, its plant's frequency response and their
margins measured, set beside the design model's (`cosim.design`).

- A loop file (TOML, ``cosim/system/loops.toml`` for the product) declares per loop the
  connected inputs at the summing point, how the excitation spreads over them (``into``)
  and how the loop's command is read from them (``out_of``; ``out_of . into`` = 1), the
  plant output of the loop (``measured``, ``measured_weights``), the multisine (amplitude
  per line, period, band, lines per decade, where its amplitude starts to rise), the
  linearity checks (``limit`` of the command, ``output_range`` of the measured output)
  and the component whose design is set beside.
- The scenario runs as written (its operating point), then the excitation starts at its
  stop time; ``transient_periods`` are discarded, ``periods`` averaged.
- Per excited line, from the spectra of one period each (the excitation d is the same in
  every period): L = -mean C / mean U (two-signal method: c the command the connection
  passed, u = c + d what the plant got), P = mean Y / mean U, and the coherence of each
  signal with d, |mean X|^2 / mean |X|^2 (1 without noise).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import CosimError, UsageError
from .excitation import Excitation, Multisine
from .margins import Margins, margins
from .scenario import Scenario, read_toml
from .system import SystemSpec

#: the product system's loops
PRODUCT_LOOPS = Path(__file__).with_name("system") / "loops.toml"
LOOP_KEYS = {"name", "description", "inputs", "into", "out_of", "measured",
             "measured_weights", "amplitude", "period", "band", "per_decade", "limit",
             "output_range", "design", "rise_above", "sampled_by"}
#: the share of a sampled controller's Nyquist frequency the excitation may reach (a line
#: above it would alias in the controller's samples onto the lines below)
NYQUIST_SHARE = 0.95


#: the coherence a line needs to count in the measured margins and deviations
MIN_COHERENCE = 0.9


class LoopFileError(UsageError):
    """A loop file is missing, unreadable or declares a loop wrongly."""


class LoopRunError(CosimError):
    """The excited run did not complete (an FMU failed, Ctrl-C), or noise hid the
    excitation: no margins."""

    def __init__(self, message: str, interrupted: bool = False, excess: float = 0.0) -> None:
        super().__init__(message)
        self.interrupted = interrupted
        self.excess = excess  # the measured output's excursion over its linear range


@dataclass(frozen=True)
class LoopSpec:
    """One loop of a loop file (see the module docstring)."""

    name: str
    description: str
    inputs: tuple[str, ...]
    into: tuple[float, ...]
    out_of: tuple[float, ...]
    measured: tuple[str, ...]
    measured_weights: tuple[float, ...]
    amplitude: float  # of each excited line (below rise_above), in the inputs' unit
    period: float  # s
    band: tuple[float, float]  # Hz
    per_decade: float
    rise_above: float | None  # Hz: the amplitude grows with the frequency above it
    limit: float | None  # largest |command| that counts as linear
    output_range: float | None  # largest excursion of the measured output that does
    design: str | None  # component whose design model is set beside
    sampled_by: str | None = None  # "component.parameter": the controller's sample time


@dataclass(frozen=True)
class LoopFile:
    path: Path
    description: str
    periods: int
    transient_periods: int
    loops: dict[str, LoopSpec]


def _numbers(value: Any, where: str, count: int | None = None) -> tuple[float, ...]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in value)):
        raise LoopFileError(f"{where} must be a list of finite numbers, got {value!r}")
    if count is not None and len(value) != count:
        raise LoopFileError(f"{where} has {len(value)} numbers, one per input ({count}) "
                            f"is needed")
    return tuple(float(v) for v in value)


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and "." in v for v in value):
        raise LoopFileError(f"{where} must be a list of 'component.variable' names, "
                            f"got {value!r}")
    return tuple(value)


def _positive(value: Any, where: str, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not (math.isfinite(value) and value > 0)):
        raise LoopFileError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _loop(entry: dict[str, Any], defaults: dict[str, Any], where: str) -> LoopSpec:
    values = {**defaults, **entry}
    unknown = sorted(set(values) - LOOP_KEYS)
    if unknown:
        raise LoopFileError(f"{where}: unknown keys {unknown} (known: {sorted(LOOP_KEYS)})")
    name = values.get("name")
    if not isinstance(name, str) or not name:
        raise LoopFileError(f"{where}: a loop needs a name")
    where = f"{where} ({name})"
    inputs = _names(values.get("inputs"), f"{where}: inputs")
    into = _numbers(values.get("into"), f"{where}: into", len(inputs))
    out_of = _numbers(values.get("out_of"), f"{where}: out_of", len(inputs))
    if abs(float(np.dot(into, out_of)) - 1.0) > 1e-9:
        raise LoopFileError(f"{where}: out_of . into = {np.dot(into, out_of):.12g}, it must "
                            f"be 1 (the excitation is one unit of the loop's command)")
    measured = _names(values.get("measured", []), f"{where}: measured")
    weights = (_numbers(values.get("measured_weights"), f"{where}: measured_weights",
                        len(measured)) if measured else ())
    band = _numbers(values.get("band"), f"{where}: band", 2)
    return LoopSpec(
        name, str(values.get("description", "")), inputs, into, out_of, measured, weights,
        _positive(values.get("amplitude"), f"{where}: amplitude") or 0.0,
        _positive(values.get("period"), f"{where}: period") or 0.0, (band[0], band[1]),
        _positive(values.get("per_decade", 40), f"{where}: per_decade") or 0.0,
        _positive(values.get("rise_above"), f"{where}: rise_above", optional=True),
        _positive(values.get("limit"), f"{where}: limit", optional=True),
        _positive(values.get("output_range"), f"{where}: output_range", optional=True),
        values.get("design"), _sampled_by(values.get("sampled_by"), where))


def _sampled_by(value: Any, where: str) -> str | None:
    if value is not None and not (isinstance(value, str) and "." in value):
        raise LoopFileError(f"{where}: sampled_by must name the controller's sample time "
                            f"parameter as 'component.parameter', got {value!r}")
    return value


def loop_file_of(system: SystemSpec) -> Path:
    """The loop file of a system: ``loops.toml`` beside its system file, else the
    product system's."""
    where = Path(system.path)
    beside = (where if where.is_dir() else where.parent) / "loops.toml"
    return beside if beside.is_file() else PRODUCT_LOOPS


def load_loops(path: str | Path | None = None) -> LoopFile:
    """The loop file at ``path`` (default: the product system's)."""
    path, data = read_toml(path if path is not None else PRODUCT_LOOPS, PRODUCT_LOOPS.parent,
                           "loop file", LoopFileError)
    counts = {key: data.get(key, default) for key, default in
              (("periods", 4), ("transient_periods", 1))}
    for key, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "periods"):
            raise LoopFileError(f"loop file {path}: {key} must be a whole number"
                                f"{' of at least 1' if key == 'periods' else ''}, got {value!r}")
    entries = data.get("loop")
    if not isinstance(entries, list) or not entries:
        raise LoopFileError(f"loop file {path}: no [[loop]] declared")
    defaults = data.get("defaults", {})
    loops: dict[str, LoopSpec] = {}
    for k, entry in enumerate(entries):
        spec = _loop(entry, defaults, f"loop file {path}, loop {k + 1}")
        if spec.name in loops:
            raise LoopFileError(f"loop file {path}: loop {spec.name!r} is declared twice")
        loops[spec.name] = spec
    return LoopFile(path, str(data.get("description", "")), counts["periods"],
                    counts["transient_periods"], loops)


@dataclass
class LoopMeasurement:
    """What one excited run of a loop gave (see the module docstring)."""

    spec: LoopSpec
    frequency_hz: np.ndarray
    loop: np.ndarray  # L = -C / U, complex
    loop_coherence: np.ndarray  # the smaller of c's and u's coherence with d
    plant: np.ndarray | None  # Y / U, complex (the plant's response), or None
    plant_coherence: np.ndarray | None
    plant_error: np.ndarray | None  # relative standard error of ``plant`` (1 sigma)
    margins: Margins
    peak_command: float  # largest |command| at the excited inputs
    peak_output: float  # largest excursion of the measured output from its mean
    checks: list[str] = field(default_factory=list)  # why it may not be linear (empty: ok)
    metadata: dict[str, Any] = field(default_factory=dict)  # the excited run's
    amplitude_scale: float = 1.0  # of the declared amplitude (`linear_run`)

    @property
    def trusted(self) -> np.ndarray:
        """The lines where the loop's coherence is at least `MIN_COHERENCE`."""
        return self.loop_coherence >= MIN_COHERENCE


def _spectra(signal: np.ndarray, first: int, samples: int, periods: int,
             lines: tuple[int, ...]) -> np.ndarray:
    """Per period (rows), the FFT of ``signal`` at ``lines`` (periods x lines)."""
    blocks = signal[first:first + samples * periods].reshape(periods, samples)
    return np.fft.rfft(blocks, axis=1)[:, list(lines)]


def relative_error(*spectra: np.ndarray) -> np.ndarray:
    """The relative standard error (1 sigma) per line of a ratio of the period means of
    ``spectra`` (periods x lines each), from their spread over the periods."""
    periods = spectra[0].shape[0]
    terms = [np.var(x, axis=0) / np.maximum(np.abs(x.mean(axis=0)) ** 2, 1e-300)
             for x in spectra]
    return np.sqrt(np.sum(terms, axis=0) / max(periods - 1, 1))


def coherence(spectra: np.ndarray) -> np.ndarray:
    """|mean X|^2 / mean |X|^2 per line over the periods (the rows)."""
    power = np.mean(np.abs(spectra) ** 2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(power > 0, np.abs(spectra.mean(axis=0)) ** 2 / power, 0.0)


def excited_run(system: SystemSpec, scenario: Scenario, spec: LoopSpec, loops: LoopFile,
                overrides: Mapping[str, Any] | None = None, scale: float = 1.0
                ) -> LoopMeasurement:
    """Run the scenario, then excite ``spec`` from its stop time on; measure."""
    from .master import simulate

    h = scenario.step
    band = spec.band
    if spec.sampled_by is not None:
        nyquist = 0.5 / _sample_time(system, scenario, overrides or {}, spec.sampled_by)
        band = (band[0], min(band[1], NYQUIST_SHARE * nyquist))
    signal = Multisine.log_spaced(spec.period, band, spec.per_decade,
                                  spec.amplitude * scale,
                                  scenario.stop_time, h, spec.rise_above)
    excitation = Excitation(spec.inputs, spec.into, signal)
    stop = scenario.stop_time + (loops.transient_periods + loops.periods) * spec.period
    result = simulate(system, scenario, overrides=dict(overrides or {}), stop_time=stop,
                      record=list(spec.measured),
                      observers=[excitation])
    if not result.completed:
        raise LoopRunError(f"loop {spec.name}: the excited run stopped at "
                           f"t={result.metadata.get('reached_time')} s: {result.status}: "
                           f"{result.message}", interrupted=result.status == "interrupted")
    measurement = measured(spec, loops, excitation, result.data, round(
        (scenario.stop_time - scenario.start_time) / h), round(spec.period / h))
    measurement.metadata = result.metadata
    return measurement


#: smaller excitations tried when a loop leaves its linear range, and the share of the
#: range the next one aims at
RETRIES, AIM = 3, 0.7


def linear_run(system: SystemSpec, scenario: Scenario, spec: LoopSpec, loops: LoopFile,
               overrides: Mapping[str, Any] | None = None, scale: float = 1.0
               ) -> LoopMeasurement:
    """`excited_run`, and again with the amplitude scaled to `AIM` of the output range
    over the excursion while the measured output leaves its range (at most `RETRIES`
    times): the loop's amplitude chosen so that it stays linear. A loop near instability
    moves much for a small excitation; one that stays beyond its range is flagged."""
    for attempt in range(RETRIES + 1):
        try:
            measurement = excited_run(system, scenario, spec, loops, overrides, scale)
        except LoopRunError as error:
            if error.interrupted or not (error.excess > 1.0 and attempt < RETRIES):
                if error.interrupted or scale == 1.0:
                    raise
                raise LoopRunError(f"{error}; at {scale:.2g} of its amplitude, as small as "
                                   f"its linear range allowed") from None
            excess = error.excess
        else:
            measurement.amplitude_scale = scale
            excess = _excess(spec, measurement.peak_output)
            if not excess > 1.0 or attempt == RETRIES:
                return measurement
        scale *= AIM / excess
    raise AssertionError("unreachable")  # pragma: no cover


def _excess(spec: LoopSpec, peak_output: float) -> float:
    """The measured output's excursion over its linear range (0 without a range)."""
    if spec.output_range is None or not math.isfinite(peak_output):
        return 0.0
    return peak_output / spec.output_range


def _sample_time(system: SystemSpec, scenario: Scenario, overrides: Mapping[str, Any],
                 name: str) -> float:
    """The value (s) a run gives the parameter ``name`` (`cosim.wiring.given_values`),
    else the model description's start value."""
    from .wiring import given_values

    component, _, variable = name.partition(".")
    value = {g.name: g.value for g in given_values(system, scenario, overrides)}.get(name)
    spec = next((c for c in system.components if c.name == component), None)
    if value is None and spec is not None:
        from fmpy import read_model_description

        described = {v.name: v for v in read_model_description(str(spec.source))
                     .modelVariables}
        value = getattr(described.get(variable), "start", None)
    try:
        ts = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise LoopFileError(f"sampled_by {name}: no such parameter with a number in the run "
                            f"(got {value!r})") from None
    if not (math.isfinite(ts) and ts > 0):
        raise LoopFileError(f"sampled_by {name}: {ts!r} s is not a sample time")
    return ts


def measured(spec: LoopSpec, loops: LoopFile, excitation: Excitation, rows: np.ndarray,
             start: int, samples: int) -> LoopMeasurement:
    """The loop's responses from an excited run: ``start`` the step the excitation starts
    at, ``samples`` the steps of one period, ``rows`` the run's rows (one per step)."""
    first = start + loops.transient_periods * samples
    lines, periods = excitation.multisine.lines, loops.periods
    applied = excitation.passed + np.outer(excitation.signal, spec.into)
    command = excitation.passed @ np.array(spec.out_of)
    C, U = (_spectra(x, first, samples, periods, lines) for x in (command, applied @ spec.out_of))
    L = -C.mean(axis=0) / U.mean(axis=0)
    window = slice(first, first + samples * periods)
    checks = []
    peak_command = float(np.abs(applied[window]).max())
    if spec.limit is not None and peak_command > spec.limit:
        checks.append(f"the command reached {peak_command:.3g}, beyond the linear limit "
                      f"{spec.limit:g}")
    plant = plant_coherence = plant_error = None
    peak_output = math.nan
    if spec.measured:
        y = rows[:, 1:1 + len(spec.measured)] @ np.array(spec.measured_weights)
        Y = _spectra(y, first, samples, periods, lines)
        plant, plant_coherence = Y.mean(axis=0) / U.mean(axis=0), np.minimum(coherence(Y),
                                                                             coherence(U))
        plant_error = relative_error(Y, U)
        peak_output = float(np.abs(y[window] - y[window].mean()).max())
        if spec.output_range is not None and peak_output > spec.output_range:
            checks.append(f"the measured output moved {peak_output:.3g}, beyond the linear "
                          f"range {spec.output_range:g}")
    loop_coherence = np.minimum(coherence(C), coherence(U))
    trusted = loop_coherence >= MIN_COHERENCE
    if trusted.sum() < 2:
        why = (f", and {'; '.join(checks)}: the loop is unstable here, or too close to it"
               if checks else " (noise hides the excitation: raise its amplitude)")
        raise LoopRunError(f"loop {spec.name}: fewer than two lines with a coherence of "
                           f"{MIN_COHERENCE}{why}", excess=_excess(spec, peak_output))
    f = excitation.multisine.frequencies
    return LoopMeasurement(spec, f, L, loop_coherence, plant, plant_coherence, plant_error,
                           margins(f[trusted], L[trusted]), peak_command, peak_output, checks)
