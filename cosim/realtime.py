"""Master parts for a live run, in libcosim's sense: a real-time `Pacer`, a `Manipulator`
that changes inputs while the run goes on, and `LiveSession`, a paced run that records
both and writes a scenario that replays it bit for bit.

- `Pacer`: communication point t_k is due at wall time w0 + (t_k - t0) / factor, on one
  schedule from the first step on, so a late step is caught up by the steps after it
  (they do not wait), never stretched into the schedule. Each step's lag behind its due
  time is kept; a step later than one step period (h / factor) is an overrun, and while
  it lasts the run is `behind`. Pause, single step, a new factor and a resume start the
  schedule anew at the current point (a pause is not caught up). ``factor = inf``: as
  fast as possible, no schedule.
- `Manipulator`: a change asked for from any thread (`request`) is checked at once
  against the input's model description and applied at the next communication point,
  from which the input holds the new value (`cosim.scenario.ManipulatedTable`); each
  change is kept with its time and source, in the result's metadata too.
- A session's result and its ``replay.toml`` (the scenario, the session's parameters, its
  manipulations and its end) give the same rows: the replay feeds the inputs from the
  same tables and ends at the same communication point (``end_time``).
"""
from __future__ import annotations

import dataclasses
import json
import math
import threading
import time as clock
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from .catalog import did_you_mean
from .checks import ValueCheckError, check_sampling, checked_value, choices, value_range
from .errors import UsageError
from .observers import Observer, Recorder, RunView, StopRun
from .scenario import Manipulation, Scenario

__all__ = ["LiveSession", "Manipulation", "ManipulationError", "Manipulator", "Pacer"]

#: a live session's defaults: how long its time base runs (s) and how often it records (s)
LIVE_STOP_TIME = 600.0
LIVE_OUTPUT_INTERVAL = 0.01


class ManipulationError(UsageError):
    """A change of an input that is refused: the line names the input and why."""


class Pacer(Observer):
    """Paces a run to the wall clock at ``factor`` x real time (see the module docstring).

    Parameters
    ----------
    factor
        Simulated seconds per wall-clock second; ``math.inf``: as fast as possible.
    """

    def __init__(self, factor: float = 1.0, wall: Callable[[], float] = clock.perf_counter
                 ) -> None:
        self._wall = wall
        self._cond = threading.Condition()
        self.factor = checked_factor(factor)
        self.paused = False
        self.behind = False
        self.overruns = 0
        self.paused_seconds = 0.0
        self._single = 0
        self._restart = True  # start the schedule at the next point
        self._stop: str | None = None
        self._origin = (0.0, 0.0)  # (wall s, simulated s) of the schedule's start
        self._lags = np.zeros(0)
        self._steps = 0
        self._h = 0.0
        self._run: RunView | None = None
        self._interrupt: Callable[[], bool] = lambda: False

    def attach(self, run: RunView) -> None:
        with self._cond:
            self._run, self._interrupt = run, run.interrupted
            self._h = run.time_base[1]
            self._lags = np.zeros(run.time_base[2])
            self._steps = self.overruns = 0
            self.paused_seconds, self.behind, self._restart = 0.0, False, True

    def set_factor(self, factor: float) -> None:
        """Run at ``factor`` x real time from the next communication point on."""
        with self._cond:
            self.factor = checked_factor(factor)
            self._restart = True
            self._cond.notify_all()

    def pause(self) -> None:
        """Hold the run at the next communication point."""
        with self._cond:
            self.paused = True
            self._cond.notify_all()

    def resume(self) -> None:
        with self._cond:
            self.paused = False
            self._restart = True
            self._cond.notify_all()

    def step_once(self) -> None:
        """While paused: let one more communication step run (no effect while running)."""
        with self._cond:
            if self.paused:
                self._single += 1
                self._cond.notify_all()

    def request_stop(self, reason: str) -> None:
        """End the run at the next recorded communication point (status "stopped")."""
        with self._cond:
            self._stop = reason
            self._cond.notify_all()

    def step_complete(self, step: int, time: float) -> None:
        with self._cond:
            self._hold(time)
            if self._stop is not None:
                if self._run is None or self._run.recorder.due(step):
                    raise StopRun(f"{self._stop} at t={time:.9g} s")
                return  # on at full speed to the next recorded point
            if self._restart:
                self._origin, self._restart = (self._wall(), time), False
            if math.isinf(self.factor):
                return
            due = self._origin[0] + (time - self._origin[1]) / self.factor
            now = self._wall()
            while now < due and not (self.paused or self._restart or self._stop
                                     or self._interrupt()):
                self._cond.wait(due - now)
                now = self._wall()
            lag = max(0.0, now - due)
            if self._steps < len(self._lags):
                self._lags[self._steps] = lag
            self._steps += 1
            self.behind = lag > self._h / self.factor
            self.overruns += self.behind

    def _hold(self, time: float) -> None:
        """Wait here while paused (a single step, a stop or Ctrl-C lets the run go on)."""
        while (self.paused and not self._single and self._stop is None
               and not self._interrupt()):
            started = self._wall()
            self._cond.wait(0.2)
            self.paused_seconds += self._wall() - started
            self._restart = True
        if self._single and self.paused:
            self._single -= 1
        elif not self.paused:
            self._single = 0

    def stats(self) -> dict[str, Any]:
        """Lag behind the schedule (s: median, 95th and 99th percentile, largest) over the
        paced steps, overruns (steps later than one step period), pause time (s)."""
        lags = self._lags[:min(self._steps, len(self._lags))]
        percentiles = (np.percentile(lags, [50, 95, 99]).tolist() if len(lags)
                       else [math.nan] * 3)
        return {"factor": self.factor, "paced_steps": int(len(lags)),
                "lag_p50": percentiles[0], "lag_p95": percentiles[1],
                "lag_p99": percentiles[2], "lag_max": float(lags.max()) if len(lags) else math.nan,
                "overruns": int(self.overruns), "paused_seconds": self.paused_seconds}


def pacing_metadata(pacer: Pacer) -> dict[str, Any]:
    """`Pacer.stats` as a result's metadata holds it (JSON: an infinite factor as "inf",
    no lag where no step was paced as null)."""
    return {key: ("inf" if value == math.inf else None if value != value else value)
            for key, value in pacer.stats().items()}


def checked_factor(factor: float) -> float:
    """A real-time factor: a number > 0 (inf: as fast as possible); ValueError else."""
    if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not factor > 0:
        raise ValueError(f"real-time factor must be a number > 0 (or inf: as fast as "
                         f"possible), got {factor!r}")
    return float(factor)


class Manipulator(Observer):
    """Changes of inputs asked for while a run goes on, applied at the next communication
    point (see the module docstring).

    Parameters
    ----------
    variables
        The inputs that may change, ``"component.variable"`` -> fmpy's ModelVariable.
    refused
        Other variables of the system -> why they cannot change while the run goes on.
    """

    def __init__(self, variables: dict[str, Any], refused: dict[str, str] | None = None
                 ) -> None:
        self.variables = variables
        self.refused = refused or {}
        self.applied: list[Manipulation] = []
        self._pending: list[tuple[str, Any, str]] = []
        self._lock = threading.Lock()
        self._tables: dict[str, Any] = {}

    @property
    def pending(self) -> list[tuple[str, Any, str]]:
        """The changes asked for and not applied yet: (variable, value, source)."""
        with self._lock:
            return list(self._pending)

    def controllable(self) -> list[dict[str, Any]]:
        """What may change: name, type, unit, min, max, start, description, choices."""
        return [{"name": name, "type": v.type, "unit": v.unit or "",
                 "min": value_range(v)[0], "max": value_range(v)[1], "start": v.start,
                 "description": v.description or "", "choices": choices(v)}
                for name, v in self.variables.items()]

    def request(self, variable: str, value: Any, source: str = "api") -> Any:
        """Ask for ``variable`` to take ``value`` from the next communication point on;
        returns the checked value. Raises `ManipulationError` naming why it is refused."""
        described = self.variables.get(variable)
        if described is None:
            why = (f" ({self.refused[variable]})" if variable in self.refused
                   else did_you_mean(variable, self.variables))
            raise ManipulationError(f"{variable}: not an input that can change while the "
                                    f"run goes on{why}")
        try:
            checked = checked_value(described, value, variable)
        except ValueCheckError as error:
            raise ManipulationError(str(error)) from None
        with self._lock:
            self._pending.append((variable, checked, source))
        return checked

    def attach(self, run: RunView) -> None:
        if not run.plan.manipulated:
            raise UsageError("a Manipulator needs a run whose scenario takes manipulations "
                             "(Scenario.manipulations = (), as LiveSession sets it)")
        self._tables = run.plan.manipulated
        self._apply(run.time_base[0])  # asked for before the start: from t0 on

    def step_complete(self, step: int, time: float) -> None:
        if self._pending:
            self._apply(time)

    def _apply(self, time: float) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for variable, value, source in pending:
            self._tables[variable].add(time, value, source)
            self.applied.append(Manipulation(time, variable, value, source))


class _Tap(Observer):
    """Holds the run's recorder, for `LiveSession.snapshot`."""

    recorder: Recorder | None = None

    def attach(self, run: RunView) -> None:
        self.recorder = run.recorder


class LiveSession:
    """A run paced to the wall clock that takes manipulations while it goes on.

    Parameters
    ----------
    scenario
        A scenario name, .toml path or `cosim.scenario.Scenario`.
    system
        A system folder, .ssd or .ssp path or `cosim.system.SystemSpec` (default: the
        scenario's, else the product's).
    parameters
        Overrides, as `cosim.run` takes them.
    factor
        Real-time factor (`Pacer`).
    stop_time
        The end of the session's time base, s (default `LIVE_STOP_TIME`, or the
        scenario's stop time if that is later); `stop` ends it earlier.
    record, output_interval
        The variables to record (default: the scenario's, else every numeric output) and
        how often, s (default `LIVE_OUTPUT_INTERVAL`, at least one step).
    """

    def __init__(self, scenario: str | Path | Scenario, *, system: Any = None,
                 parameters: dict[str, Any] | None = None, factor: float = 1.0,
                 stop_time: float | None = None, record: list[str] | None = None,
                 output_interval: float | None = None) -> None:
        from .api import scenario_and_system
        from .wiring import NUMERIC, ConfigurationError, default_record, start_values

        loaded, self.system = scenario_and_system(scenario, system)
        self.scenario = dataclasses.replace(loaded, manipulations=loaded.manipulations or ())
        self.parameters = dict(parameters or {})
        self.stop_time = stop_time if stop_time is not None else max(
            LIVE_STOP_TIME, self.scenario.stop_time)
        self.output_interval = output_interval if output_interval is not None else (
            max(1, round(LIVE_OUTPUT_INTERVAL / self.scenario.step)) * self.scenario.step)
        described = _descriptions(self.system)
        sources = {(c.end_component, c.end_variable): f"{c.start_component}.{c.start_variable}"
                   for c in self.system.connections}
        changeable, refused = {}, {}
        for comp, d in described.items():
            for v in d.variables.values():
                name, source = f"{comp}.{v.name}", sources.get((comp, v.name))
                if v.causality == "input" and v.type in NUMERIC and source is None:
                    changeable[name] = v
                else:
                    refused[name] = _why_fixed(v, source)
        self.manipulator = Manipulator(changeable, refused)
        # the run's start values and the sample time, checked now (ConfigurationError)
        self._starts = start_values(self.system, self.scenario, self.parameters, described)
        try:
            check_sampling(described, self._starts, self.scenario.step)
        except ValueCheckError as error:
            raise ConfigurationError(str(error)) from None
        self.pacer = Pacer(factor)
        self.record = list(record or self.scenario.record
                           or default_record(list(described), described))
        self.names = ["time", *self.record]
        self.result: Any = None
        self._tap = _Tap()
        self._state = "ready"

    def initial_value(self, variable: str) -> Any:
        """The value the input ``variable`` starts the run with: its scenario table at the
        start time, else the session's or the scenario's value, else the model
        description's start (as a bool, int or float)."""
        described = self.manipulator.variables[variable]
        table = next((t for t in self.scenario.inputs if t.variable == variable), None)
        if table is not None:
            return checked_value(described, table.at(self.scenario.start_time), variable)
        component, _, name = variable.partition(".")
        if name in self._starts.get(component, {}):
            return self._starts[component][name]
        return checked_value(described, described.start, variable)

    @property
    def state(self) -> str:
        """"ready", "running", "paused" or "ended"."""
        return "paused" if self._state == "running" and self.pacer.paused else self._state

    def run(self) -> Any:
        """Run the session to its stop time or until `stop` (blocking; from the main
        thread, where the master holds Ctrl-C); returns the `cosim.master.RunResult`,
        its metadata with ``manipulations`` and ``pacing``."""
        from .master import simulate

        if self._state != "ready":
            raise UsageError("a LiveSession runs once: make a new one to run again")
        self._state = "running"
        try:
            self.result = simulate(self.system, self.scenario, overrides=self.parameters,
                                   stop_time=self.stop_time, record=self.record,
                                   output_interval=self.output_interval,
                                   observers=[self.manipulator, self.pacer, self._tap])
        finally:
            self._state = "ended"
        self.result.metadata["pacing"] = pacing_metadata(self.pacer)
        return self.result

    def stop(self, reason: str = "stopped from the page") -> None:
        """End the session at the next recorded communication point."""
        self.pacer.request_stop(reason)

    def snapshot(self, since_row: int = 0) -> tuple[int, np.ndarray]:
        """(rows recorded so far, those from ``since_row`` on), safe from any thread."""
        recorder = self._tap.recorder
        if recorder is None:
            return 0, np.zeros((0, len(self.names)))
        rows = recorder.rows
        return rows, recorder.data[since_row:rows].copy()

    def write(self, out: Path, data_format: str = "csv") -> dict[str, Path]:
        """The result as `maglev run` writes it, and ``replay.toml`` beside it."""
        from .results import write_result

        if self.result is None:
            raise UsageError("the session has not run yet: nothing to write")
        paths = write_result(self.result, Path(out), self.scenario.name,
                             data_format=data_format)
        replay = Path(out) / "replay.toml"
        partial = replay.with_name(".replay.toml.tmp")
        partial.write_text(self.replay_scenario())
        partial.replace(replay)
        return {**paths, "replay": replay}

    def replay_scenario(self) -> str:
        """A scenario (TOML) that gives this session's rows bit for bit."""
        scenario, meta = self.scenario, self.result.metadata
        lines = [f"# live session of {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
                 f"status {meta['status']}: `maglev run` on this file gives its rows",
                 f"base = {json.dumps(str(scenario.path))}",
                 f"stop_time = {self.stop_time!r}  # the session's time base"]
        if meta.get("reached_time") is not None and self.result.status != "completed":
            lines.append(f"end_time = {meta['reached_time']!r}  # where it ended")
        for key in ("input_file", "parameters_file"):
            if getattr(scenario, key) is not None:
                lines.append(f"{key} = {json.dumps(str(getattr(scenario, key)))}")
        lines.append("manipulations = [")
        lines += [f"  {{ time = {m['time']!r}, variable = {json.dumps(m['variable'])}, "
                  f"value = {_toml(m['value'])}, source = {json.dumps(m['source'])} }},"
                  for m in meta.get("manipulations", [])]
        lines += ["]", "[parameters]"]
        lines += [f"{json.dumps(k)} = {_toml(v)}" for k, v in self.parameters.items()]
        lines += ["[output]", f"record = {json.dumps(self.record)}",
                  f"interval = {self.output_interval!r}", ""]
        return "\n".join(lines)


def _why_fixed(variable: Any, source: str | None) -> str:
    """Why a variable cannot change while a run goes on: it is fed by the connection from
    ``source``, it is a parameter, or it is an output."""
    if source is not None:
        return f"fed by the connection from {source}"
    if variable.causality == "parameter":
        return f"{variable.variability} parameter: set it for the whole run (parameters=...)"
    return f"{'an' if variable.causality[0] in 'aeiou' else 'a'} {variable.causality}"


def _toml(value: Any) -> str:
    """A value as TOML: Booleans, numbers (repr: read back exactly), text."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value))


def _descriptions(system: Any) -> dict[str, Any]:
    """Per component, its model description's variables by name (no FMU instantiated)."""
    from fmpy import read_model_description

    out = {}
    for spec in system.components:
        description = read_model_description(str(spec.source), validate=False)
        out[spec.name] = SimpleNamespace(description=description, variables={
            v.name: v for v in description.modelVariables})
    return out
