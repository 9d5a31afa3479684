"""Metrics of a run: one library for the report, the sweeps (`maglev sweep`) and the tests.

Two layers:

- array functions (`first_reach`, `overshoot`, `window`, `first_within`, `settling`) on
  time and value arrays;
- run metrics on a result (anything with ``column(name)``: a `RunResult` or a
  `LoadedResult`), each a small function with keyword options that returns one float
  in SI units (the report converts to mm or %). They are listed in `METRICS` by the name
  a study file uses, with the direction that is worse (for the summary's worst cases).

A window ``start``/``stop`` always means start <= t <= stop (s).
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from .errors import UsageError

GAPS = tuple(f"plant.d[{i}]" for i in range(1, 5))
COIL_CURRENTS = tuple(f"plant.i_meas[{i}]" for i in range(1, 5))


class Columns(Protocol):
    def column(self, name: str) -> np.ndarray: ...


def first_reach(time: np.ndarray, value: np.ndarray, start: float, target: float) -> float:
    """Time after ``start`` at which ``value`` first reaches ``target`` (inf if never), s."""
    after = time >= start
    reached = (value[after] >= target) if target >= 0 else (value[after] <= target)
    if not reached.any():
        return float("inf")
    return float(time[after][np.argmax(reached)] - start)


def overshoot(time: np.ndarray, value: np.ndarray, start: float, initial: float,
              target: float) -> float:
    """Peak beyond the target after ``start``, relative to the step size (0.15 = 15 %)."""
    after = value[time >= start]
    step = target - initial
    peak = after.max() if step >= 0 else after.min()
    return float((peak - target) / step)


def window(time: np.ndarray, value: np.ndarray, start: float, stop: float = np.inf
           ) -> np.ndarray:
    """Values with start <= t <= stop."""
    return value[(time >= start) & (time <= stop)]


def first_within(time: np.ndarray, value: np.ndarray, start: float, target: float,
                 tolerance: float) -> float:
    """Time after ``start`` at which ``value`` first comes within ``tolerance`` of
    ``target`` (inf if never), s: 'reaching' a set point without overshoot."""
    after = time >= start
    inside = np.abs(value[after] - target) <= tolerance
    if not inside.any():
        return float("inf")
    return float(time[after][np.argmax(inside)] - start)


def settling(time: np.ndarray, value: np.ndarray, start: float, target: float,
             tolerance: float) -> float:
    """Time after ``start`` from which ``value`` stays within ``tolerance`` of ``target``
    to the end (inf if the last value is outside), s."""
    after = time >= start
    outside = np.flatnonzero(np.abs(value[after] - target) > tolerance)
    if not len(outside):
        return 0.0
    if outside[-1] == after.sum() - 1:
        return math.inf
    return float(time[after][outside[-1] + 1] - start)


# ----- run metrics -----
class MetricError(UsageError):
    """A metric is unknown, has bad options, or needs a variable the run did not record."""


def _column(result: Columns, name: str) -> np.ndarray:
    try:
        return result.column(name)
    except (KeyError, ValueError):
        raise MetricError(f"the run did not record {name}") from None


def _in(result: Columns, name: str, start: float, stop: float) -> np.ndarray:
    values = window(_column(result, "time"), _column(result, name), start, stop)
    if not len(values):
        raise MetricError(f"no samples of {name} in {start} s <= t <= {stop} s")
    return values


def step_overshoot(result: Columns, *, variable: str, start: float, target: float,
                   initial: float = 0.0) -> float:
    """Overshoot of a step from ``initial`` to ``target`` at ``start``, as a fraction of the
    step (0.16 = 16 %)."""
    return overshoot(_column(result, "time"), _column(result, variable), start, initial, target)


def time_to_reach(result: Columns, *, variable: str, start: float, target: float) -> float:
    """Time after ``start`` until ``variable`` first reaches ``target``, s (inf: never)."""
    return first_reach(_column(result, "time"), _column(result, variable), start, target)


def time_to_within(result: Columns, *, variable: str, start: float, target: float,
                   tolerance: float) -> float:
    """Time after ``start`` until ``variable`` first comes within ``tolerance`` of
    ``target``, s (inf: never)."""
    return first_within(_column(result, "time"), _column(result, variable), start, target,
                        tolerance)


def settling_time(result: Columns, *, variable: str, start: float, target: float,
                  tolerance: float) -> float:
    """Time after ``start`` from which ``variable`` stays within ``tolerance`` of
    ``target``, s (inf: not settled at the end)."""
    return settling(_column(result, "time"), _column(result, variable), start, target,
                    tolerance)


def peak_deviation(result: Columns, *, variable: str, reference: float = 0.0,
                   start: float = 0.0, stop: float = math.inf) -> float:
    """Largest |variable - reference| in the window, in the variable's unit (the DOFs
    z, alpha, beta, delta: m or rad)."""
    return float(np.abs(_in(result, variable, start, stop) - reference).max())


def min_gap(result: Columns, *, start: float = 0.0, stop: float = math.inf) -> float:
    """Smallest of the four true air gaps in the window, m."""
    return float(min(_in(result, gap, start, stop).min() for gap in GAPS))


def contact_samples(result: Columns, *, start: float = 0.0, stop: float = math.inf) -> float:
    """Recorded points with rail or skid contact in the window."""
    return float(_in(result, "plant.contact", start, stop).sum())


def mean(result: Columns, *, variable: str, start: float = 0.0,
         stop: float = math.inf) -> float:
    """Mean of ``variable`` over the recorded points of the window, its unit."""
    return float(_in(result, variable, start, stop).mean())


def peak(result: Columns, *, variable: str, start: float = 0.0,
         stop: float = math.inf) -> float:
    """Largest value of ``variable`` in the window, its unit."""
    return float(_in(result, variable, start, stop).max())


def levitation_power_mean(result: Columns, *, start: float = 0.0,
                          stop: float = math.inf) -> float:
    """Mean levitation input power (electronics + coils, `plant.P_lev`), W."""
    return mean(result, variable="plant.P_lev", start=start, stop=stop)


def levitation_power_peak(result: Columns, *, start: float = 0.0,
                          stop: float = math.inf) -> float:
    """Peak levitation input power (`plant.P_lev`), W."""
    return peak(result, variable="plant.P_lev", start=start, stop=stop)


def drive_copper_loss(result: Columns, *, start: float = 0.0, stop: float = math.inf) -> float:
    """Mean copper loss of the four drives (`plant.P_cu_prop`), W."""
    return mean(result, variable="plant.P_cu_prop", start=start, stop=stop)


def final_position_error(result: Columns, *, last: float = 1.0) -> float:
    """Feed position, mean over the last ``last`` seconds, minus the rest position the
    controller aims at at the end (the reference rounded to the 6 cm grid,
    `controller.x_target`), m. A mean, so that a residual swing in the cogging well does
    not make the value depend on where the run stops."""
    time = _column(result, "time")
    x = window(time, _column(result, "plant.x"), time[-1] - last)
    return float(x.mean() - _column(result, "controller.x_target")[-1])


def rest_error(result: Columns, *, last: float = 1.0) -> float:
    """|`final_position_error`|: how far the feed comes to rest from its target, m."""
    return abs(final_position_error(result, last=last))


def residual_swing(result: Columns, *, last: float = 4.0) -> float:
    """Peak-to-peak of the feed position over the last ``last`` seconds, m: the swing the
    cogging well is left with (about 1 % damped, so it lasts)."""
    time = _column(result, "time")
    x = window(time, _column(result, "plant.x"), time[-1] - last)
    return float(x.max() - x.min())


def _driven(result: Columns) -> np.ndarray:
    """Whether the drives carry current at each recorded point (copper loss above 1 uW)."""
    return _column(result, "plant.P_cu_prop") > 1e-6


def drives_off_after(result: Columns) -> float:
    """Time from which the drives stay off to the end of the run, s: when the feed came to
    rest in the cogging well (inf: they are on at the end, no arrival)."""
    time, driven = _column(result, "time"), _driven(result)
    if driven[-1]:
        return math.inf
    on = np.flatnonzero(driven)
    return float(time[on[-1] + 1]) if on.size else float(time[0])


def drive_engagements(result: Columns) -> float:
    """How often the drives switch on (1 for one move; more is a re-engagement)."""
    driven = _driven(result).astype(np.int8)
    return float(np.count_nonzero(np.diff(driven) > 0) + driven[0])


def holding_thrust(result: Columns, *, start: float, stop: float, mass: float) -> float:
    """Thrust that holds the speed in the window, N, by the momentum balance: the mean
    step-averaged thrust less the mass times the mean acceleration,
    F_hold = mean(F_prop_avg) - m (v(stop) - v(start)) / (stop - start); at zero net
    acceleration it is the mean thrust, and it equals the drag."""
    time = _column(result, "time")
    speed = window(time, _column(result, "plant.v_x"), start, stop)
    span = window(time, time, start, stop)
    acceleration = (speed[-1] - speed[0]) / (span[-1] - span[0])
    return mean(result, variable="plant.F_prop_avg", start=start, stop=stop) - mass * acceleration


def peak_coil_current(result: Columns, *, start: float = 0.0,
                      stop: float = math.inf) -> float:
    """Largest |coil current| of the four magnets in the window, A."""
    return float(max(np.abs(_in(result, c, start, stop)).max() for c in COIL_CURRENTS))


def coil_current_mean(result: Columns, *, start: float = 0.0, stop: float = math.inf) -> float:
    """Largest |mean coil current| of the four magnets in the window, A (in zero-power
    mode the currents the load leaves; otherwise the currents that carry it)."""
    return float(max(abs(_in(result, c, start, stop).mean()) for c in COIL_CURRENTS))


def _gaps(result: Columns) -> np.ndarray:
    """The four true air gaps, samples x corners, m."""
    return np.stack([_column(result, g) for g in GAPS], axis=1)


def gap_change(result: Columns) -> float:
    """Mean over the four gaps of |d(end) - d(start)|, m (a torsion step moves each
    gap by a/4 per rad, paper eq. 13)."""
    gaps = _gaps(result)
    return float(np.abs(gaps[-1] - gaps[0]).mean())


def gaps_settled_after(result: Columns, *, start: float, target: float,
                       tolerance: float) -> float:
    """Time after ``start`` from which every gap stays within ``tolerance`` of
    ``target`` to the end of the run (inf if they are not all within at the end), s."""
    time = _column(result, "time")
    gaps = _gaps(result)
    unsettled = np.flatnonzero(~np.all(np.abs(gaps - target) < tolerance, axis=1))
    if not len(unsettled):
        return 0.0
    if unsettled[-1] + 1 >= len(time):
        return math.inf
    return float(time[unsettled[-1] + 1] - start)


def _moving(result: Columns, speed: float) -> np.ndarray:
    return np.abs(_column(result, "plant.v_x")) > speed


def moving_mean(result: Columns, *, variable: str, speed: float = 0.05) -> float:
    """Mean of ``variable`` over the samples where the vehicle moves faster than
    ``speed`` (m/s)."""
    return float(_column(result, variable)[_moving(result, speed)].mean())


def moving_peak(result: Columns, *, variable: str, speed: float = 0.05) -> float:
    """Largest ``variable`` over the samples where the vehicle moves faster than
    ``speed`` (m/s)."""
    return float(_column(result, variable)[_moving(result, speed)].max())


def joint_peak_ratio(result: Columns, *, variable: str, first_joint: float,
                     joint_pitch: float, sensors: tuple[float, ...] | list[float],
                     within: float = 0.02, speed: float = 0.05) -> float:
    """Largest |variable| while moving with some gap sensor within ``within`` (m) of a
    rail joint, over the largest |variable| while moving elsewhere. The joints lie at
    ``first_joint`` + k ``joint_pitch`` (m), the sensors at ``sensors`` (m, x relative
    to the vehicle)."""
    x = _column(result, "plant.x")
    near = np.zeros(len(x), dtype=bool)
    for offset in sensors:
        phase = np.mod(x + offset - first_joint, joint_pitch)
        near |= np.minimum(phase, joint_pitch - phase) < within
    value, moving = np.abs(_column(result, variable)), _moving(result, speed)
    return float(value[moving & near].max() / max(value[moving & ~near].max(), 1e-12))


def corner_offset_peak(result: Columns, *, start: float, stop: float, lateral: float,
                       longitudinal: float) -> float:
    """Largest gap offset (m) one of z, alpha, beta, delta alone gives at a corner, over
    the window: |z|, |alpha| a/2, |beta| l/2, |delta| a/4 (a, l the magnet spacings,
    eq. 13)."""
    scales = (("z", 1.0), ("alpha", lateral / 2), ("beta", longitudinal / 2),
              ("delta", lateral / 4))
    return max(peak_deviation(result, variable=f"plant.{dof}", start=start, stop=stop) * scale
               for dof, scale in scales)


#: the units of loop margins, by the end of their quantity's name
MARGIN_UNITS = (("_hz", "Hz"), ("_deg", "deg"), ("_db", "dB"), ("_s", "s"))


def _margin_unit(options: dict[str, Any]) -> str:
    quantity = str(options.get("quantity", ""))
    return next((unit for suffix, unit in MARGIN_UNITS if quantity.endswith(suffix)), "1")


def _margin_worse(options: dict[str, Any]) -> str:
    """A negative lower gain margin is worse the nearer it comes to 0 dB."""
    return "higher" if str(options.get("quantity", "")).endswith("lower_gain_margin_db") \
        else "lower"


def loop_margin(result: Any, *, loop: str, quantity: str) -> float:
    """A margin of ``loop`` from a loop analysis (`cosim.loop_analysis.LoopAnalysis`):
    ``quantity`` one of its `QUANTITIES` (crossover_hz, phase_margin_deg,
    lower_gain_margin_db, upper_gain_margin_db, delay_margin_s, modulus_margin),
    measured, or the design's with "predicted_" before it. A study with this metric
    excites its loops instead of running the scenario once."""
    if not hasattr(result, "margin"):
        raise MetricError("loop_margin reads a loop analysis, not a run's series")
    return float(result.margin(loop, quantity))


@dataclass(frozen=True)
class RunMetric:
    """A run metric by name: its function, its unit, which direction is worse, and the
    outputs it reads (besides its ``variable`` option, if it has one)."""

    function: Callable[..., float]
    unit: str
    worse: str  # "higher" or "lower"
    reads: tuple[str, ...] = ()
    #: where they depend on the options: the unit and the worse direction as functions
    unit_of: Callable[[dict[str, Any]], str] | None = None
    worse_of: Callable[[dict[str, Any]], str] | None = None

    def __call__(self, result: Columns, **options: Any) -> float:
        return self.function(result, **options)

    def worse_with(self, options: dict[str, Any]) -> str:
        """Which direction is worse with these options."""
        return self.worse if self.worse_of is None else self.worse_of(options)

    def unit_with(self, options: dict[str, Any]) -> str:
        """The unit of the values with these options."""
        return self.unit if self.unit_of is None else self.unit_of(options)

    def variables(self, options: dict[str, Any]) -> tuple[str, ...]:
        """The recorded outputs this metric needs with these options."""
        return self.reads + ((str(options["variable"]),) if "variable" in options else ())


METRICS: dict[str, RunMetric] = {
    "overshoot": RunMetric(step_overshoot, "1", "higher"),
    "time_to_reach": RunMetric(time_to_reach, "s", "higher"),
    "time_to_within": RunMetric(time_to_within, "s", "higher"),
    "settling_time": RunMetric(settling_time, "s", "higher"),
    "peak_deviation": RunMetric(peak_deviation, "", "higher"),
    "min_gap": RunMetric(min_gap, "m", "lower", GAPS),
    "contact_samples": RunMetric(contact_samples, "1", "higher", ("plant.contact",)),
    "mean": RunMetric(mean, "", "higher"),
    "peak": RunMetric(peak, "", "higher"),
    "levitation_power_mean": RunMetric(levitation_power_mean, "W", "higher", ("plant.P_lev",)),
    "levitation_power_peak": RunMetric(levitation_power_peak, "W", "higher", ("plant.P_lev",)),
    "drive_copper_loss": RunMetric(drive_copper_loss, "W", "higher", ("plant.P_cu_prop",)),
    "final_position_error": RunMetric(final_position_error, "m", "higher",
                                      ("plant.x", "controller.x_target")),
    "rest_error": RunMetric(rest_error, "m", "higher", ("plant.x", "controller.x_target")),
    "residual_swing": RunMetric(residual_swing, "m", "higher", ("plant.x",)),
    "drives_off_after": RunMetric(drives_off_after, "s", "higher", ("plant.P_cu_prop",)),
    "drive_engagements": RunMetric(drive_engagements, "1", "higher", ("plant.P_cu_prop",)),
    "holding_thrust": RunMetric(holding_thrust, "N", "higher",
                                ("plant.F_prop_avg", "plant.v_x")),
    "peak_coil_current": RunMetric(peak_coil_current, "A", "higher", COIL_CURRENTS),
    "coil_current_mean": RunMetric(coil_current_mean, "A", "higher", COIL_CURRENTS),
    "gap_change": RunMetric(gap_change, "m", "higher", GAPS),
    "gaps_settled_after": RunMetric(gaps_settled_after, "s", "higher", GAPS),
    "moving_mean": RunMetric(moving_mean, "", "higher", ("plant.v_x",)),
    "moving_peak": RunMetric(moving_peak, "", "higher", ("plant.v_x",)),
    "joint_peak_ratio": RunMetric(joint_peak_ratio, "1", "higher", ("plant.x", "plant.v_x")),
    "corner_offset_peak": RunMetric(corner_offset_peak, "m", "higher",
                                    ("plant.z", "plant.alpha", "plant.beta", "plant.delta")),
    "loop_margin": RunMetric(loop_margin, "", "lower", unit_of=_margin_unit,
                             worse_of=_margin_worse),
}


def check_options(metric: str, options: dict[str, Any]) -> RunMetric:
    """The named metric, after checking that ``options`` fit its keywords (MetricError
    naming the metric and what is wrong)."""
    if metric not in METRICS:
        raise MetricError(f"unknown metric {metric!r}; known: {', '.join(METRICS)}")
    found = METRICS[metric]
    try:
        inspect.signature(found.function).bind(None, **options)
    except TypeError as error:
        raise MetricError(f"metric {metric}: {error}") from None
    return found
