"""The fixed-step co-simulation master: any FMI 2.0 CS FMUs described by an SSP system.

`simulate` is one straight sequence (as in FMPy's custom-input example): load and check
(`cosim.wiring`), names to value references once, instantiate and initialize
(`cosim.algorithms.initialize`), loop with the chosen algorithm (the calls
`cosim.wiring.schedule` lists for Gauss-Seidel or Jacobi, made by
`cosim.algorithms.Scheduled`, or compiled by `cosim.compiled_steps` where its module is
built),
record (`cosim.observers.Recorder`), terminate in `finally`.

- Time is an integer step counter: t_k = t0 + k h with h = (stop - t0) / n, so the last
  step lands on the stop time exactly. Row 0 holds the initial values at t0.
- Initialization: parameters (system bindings, then overrides) and scenario inputs in
  initialization mode; see `cosim.algorithms` for the order and for what each algorithm
  passes when.
- Scenario inputs are set at t_k for the step that starts there.
- Status: warnings are logged and the run goes on; discard, error or fatal stop the
  run at the last complete communication point, with the FMU's name, the time and its
  last log lines; a failed instance is not called again. The rows so far are kept.
- Ctrl-C: from loading the FMUs to freeing them, SIGINT is held
  (`cosim.interrupts.held_interrupts`): it stops the run at the next communication point
  (or between the initialization calls) with status "interrupted"; whatever fails after
  a Ctrl-C is reported as "interrupted", never blamed on an FMU.
- Observers (`cosim.observers.Observer`) may wrap the master's FMI calls (to time them),
  see the run once it is set up, and are told of each completed step; one may end the
  run there (`StopRun`: status "stopped", the rows kept).
- A scenario with ``manipulations`` feeds every unconnected input from a table that
  takes changes (`cosim.scenario.ManipulatedTable`); its ``end_time`` ends the run at
  that communication point of the time base of its stop time (a live session stopped
  there, replayed).
"""
from __future__ import annotations

import collections
import dataclasses
import itertools
import logging
import platform
import time as clock
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from .algorithms import Exchange, Scheduled, initialize
from .checks import ValueCheckError, check_sampling
from .fmu import Component, FmuError, KeptInstances
from .interrupts import Interrupt, held_interrupts
from .observers import Observer, Recorder, RunView, StopRun
from .scenario import Scenario
from .system import SystemSpec, check_connections
from .wiring import (ConfigurationError, Plan, default_record, known_algorithm, start_values,
                     step_count, steps_per_output)

__all__ = ["ConfigurationError", "RunResult", "simulate"]
log = logging.getLogger("cosim")


@dataclass
class RunResult:
    """Recorded time series and what happened."""

    status: str  # "completed", or the FMI status that stopped the run
    message: str
    names: list[str]  # "time", then "component.variable"
    units: list[str]
    data: np.ndarray  # rows x columns
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.names.index(name)]

    def interrupted(self, message: str) -> "RunResult":
        """The same rows, flagged as stopped by the user (e.g. while they were written)."""
        if self.status == "interrupted":
            return self
        if not self.completed:  # keep why it had stopped
            message += f" (the run had stopped: {self.status}: {self.message})"
        metadata = {**self.metadata, "status": "interrupted", "message": message}
        return dataclasses.replace(self, status="interrupted", message=message,
                                   metadata=metadata)


def simulate(system: SystemSpec, scenario: Scenario, *, overrides: dict[str, Any] | None = None,
             step: float | None = None, stop_time: float | None = None,
             algorithm: str | None = None, record: list[str] | None = None,
             plot: list | None = None, output_interval: float | None = None,
             progress: Callable[[int], Iterator] | None = None,
             instances: KeptInstances | None = None,
             observers: Sequence[Observer] = ()) -> RunResult:
    """Run the scenario on the system; never raises for FMU failures (see `status`).

    Raises `ConfigurationError` (and `SystemFileError`) before anything runs when the
    setup is wrong, including a name in ``plot`` that is not recorded. ``progress(n)``
    may wrap the step loop (e.g. a tqdm bar). ``output_interval`` (s, an integer
    multiple of the step) records every n-th communication point (t0, its multiples and
    the last point), not every one. Ctrl-C stops the run with status "interrupted" (see
    the module docstring). With ``instances`` the FMU instances come from there and go
    back there (reset) after the run instead of being loaded and freed. ``observers``:
    see the module docstring.
    """
    algorithm = known_algorithm(algorithm or scenario.algorithm)
    t0, h, n_steps, stop, every, n_run = _time_base(scenario, step, stop_time, output_interval)
    with held_interrupts() as interrupt:
        components = load_components(system, instances)
        order = [spec.name for spec in system.components]
        try:
            check_connections(system, components)
            starts = start_values(system, scenario, overrides or {}, components)
            try:
                check_sampling(components, starts, h)
            except ValueCheckError as error:  # one class for every setup error of a run
                raise ConfigurationError(str(error)) from None
            if record is None:
                record = list(scenario.record) or default_record(order, components)
            plan = Plan(order, components, system, scenario, record, starts)
            plan.check_plot(plot or [], components)
            exchange = Exchange(plan, components, observers)
            recorder = Recorder(plan, exchange.values, n_run, every)
            view = RunView(plan, components, recorder, (t0, h, n_steps, stop),
                           lambda: interrupt.requested, exchange.modify)
            for observer in observers:
                observer.attach(view)
        except BaseException:
            release_components(components, instances)
            raise
        metadata = _metadata(system, scenario, components, algorithm, h, t0, stop, every,
                             overrides or {})
        metadata["descriptions"] = _descriptions(plan.names, components)
        started = clock.perf_counter()
        status, message, warnings = _run(
            exchange, recorder, algorithm, starts, interrupt, (t0, h, n_steps, stop), n_run,
            progress, [recorder, *observers], instances)
    for w in warnings[:20]:
        log.warning("%s", w)
    table = recorder.table
    if scenario.manipulations is not None:  # what the run was given and took
        metadata["manipulations"] = _changes(plan)
    metadata.update(status=status, message=message, rows=len(table),
                    reached_time=float(table[-1, 0]) if len(table) else None,
                    wall_seconds=clock.perf_counter() - started, warnings=warnings[:200])
    return RunResult(status, message, plan.names, plan.units, table, metadata)


def load_components(system: SystemSpec, instances: KeptInstances | None
                    ) -> dict[str, Component]:
    """The system's components: loaded, or taken from ``instances``."""
    components: dict[str, Component] = {}
    try:
        for spec in system.components:
            components[spec.name] = (Component(spec.source, spec.name) if instances is None
                                     else instances.take(spec.source, spec.name))
    except BaseException as error:
        release_components(components, instances)
        if isinstance(error, FmuError):
            raise ConfigurationError(str(error)) from None
        raise
    return components


def release_components(components: dict[str, Component],
                       instances: KeptInstances | None) -> None:
    """End the components `load_components` gave: free them, or give them back."""
    for c in components.values():
        if instances is None:
            c.terminate_and_free()
        else:
            instances.give_back(c)


def _metadata(system: SystemSpec, scenario: Scenario, components: dict[str, Component],
              algorithm: str, h: float, t0: float, stop: float, every: int,
              overrides: dict[str, Any]) -> dict[str, Any]:
    return {
        "scenario": scenario.name, "scenario_file": str(scenario.path),
        "system": str(system.path), "algorithm": algorithm, "step": h, "start_time": t0,
        "stop_time": stop, "output_interval": every * h,
        "overrides": {k: str(v) for k, v in overrides.items()},
        "fmus": {name: {"file": str(c.path), "guid": c.description.guid,
                        "model": c.description.modelName,
                        "generation_tool": c.description.generationTool,
                        "fmi_version": c.description.fmiVersion}
                 for name, c in components.items()},
        "python": platform.python_version(), "plot": list(scenario.plot),
        **{key: str(getattr(scenario, key)) for key in ("input_file", "parameters_file")
           if getattr(scenario, key) is not None},
        **({} if scenario.end_time is None else {"end_time": scenario.end_time}),
    }


def _descriptions(names: list[str], components: dict[str, Component]) -> dict[str, str]:
    """The model descriptions' text of the recorded variables, by column name."""
    out = {"time": "time"}
    for name in names[1:]:
        component, _, variable = name.partition(".")
        out[name] = components[component].variables[variable].description or ""
    return out


def _run(exchange: Exchange, recorder: Recorder, algorithm: str,
         starts: dict[str, dict[str, Any]], interrupt: Interrupt,
         time_base: tuple[float, float, int, float], n_run: int,
         progress: Callable[[int], Iterator] | None, observers: list[Observer],
         instances: KeptInstances | None) -> tuple[str, str, list[str]]:
    """Initialize, take the first ``n_run`` steps of the time base, release the
    components: (status, message, warnings). The recorder keeps the rows of every
    complete communication point."""
    t0, h, n_steps, stop = time_base
    status, message = "completed", ""
    interrupt.escalate = True
    try:
        initialize(exchange, starts, t0, stop, interrupt.check)
        recorder.record(t0)
        advance = _stepping(exchange, recorder, algorithm, interrupt, time_base, observers)
        steps = iter(progress(n_run)) if progress else None
        for k0 in range(0, n_run, CHUNK):
            k1 = min(n_run, k0 + CHUNK)
            advance(k0, k1)
            if steps is not None:  # the progress bar: on by the steps taken
                collections.deque(itertools.islice(steps, k1 - k0), maxlen=0)
    except StopRun as stopped:
        status, message = "stopped", str(stopped)
    except FmuError as error:
        if interrupt.requested:  # a second Ctrl-C inside the FMU's code: not its failure
            status, message = "interrupted", "interrupted by the user"
        else:
            status, message = error.status, str(error)
            log.error("%s", message)
    except KeyboardInterrupt:
        status, message = "interrupted", "interrupted by the user"
    finally:
        interrupt.escalate = False
        components = exchange.components
        warnings = [f"{name}: {w}" for name, c in components.items() for w in c.warnings]
        release_components(components, instances)
    return status, message, warnings



def _changes(plan: Plan) -> list[dict[str, Any]]:
    """The manipulations of the run's inputs, in time order."""
    changes = [m for table in plan.manipulated.values() for m in table.changes()]
    return [dataclasses.asdict(m) for m in sorted(changes, key=lambda m: m.time)]


def _time_base(scenario: Scenario, step: float | None, stop_time: float | None,
               output_interval: float | None) -> tuple[float, float, int, float, int, int]:
    """(t0, step h, steps, stop time, steps per recorded row, steps to run): h is the
    step rounded so that t_n is the stop time (s)."""
    t0 = scenario.start_time
    stop = scenario.stop_time if stop_time is None else stop_time
    n_steps = step_count(t0, stop, scenario.step if step is None else step)
    h = (stop - t0) / n_steps
    every = steps_per_output(output_interval if output_interval is not None
                             else scenario.output_interval, h)
    n_run = n_steps if scenario.end_time is None else _end_step(scenario.end_time, t0, h,
                                                                n_steps, every)
    return t0, h, n_steps, stop, every, n_run


def _end_step(end_time: float, t0: float, h: float, n_steps: int, every: int) -> int:
    """The number of steps that end at ``end_time`` (s): a recorded communication point
    after the start, at most the stop time."""
    k = round((end_time - t0) / h)
    if (not 1 <= k <= n_steps or abs(t0 + k * h - end_time) > 1e-9 * max(1.0, abs(end_time))
            or (k % every and k != n_steps)):
        raise ConfigurationError(f"end_time {end_time:g} s is not a recorded communication "
                                 f"point after the start and up to the stop time (step "
                                 f"{h:g} s, a row every {every} steps)")
    return k


#: steps per call of the step loop (between progress updates; Ctrl-C stops at the next step)
CHUNK = 200


def _stepping(exchange: Exchange, recorder: Recorder, algorithm: str, interrupt: Interrupt,
              time_base: tuple[float, float, int, float], observers: list[Observer]
              ) -> Callable[[int, int], None]:
    """advance(k0, k1): steps k0 .. k1-1, compiled (`cosim.compiled_steps`) where it can
    run, else by the Python algorithm with every observer told of each step."""
    from . import compiled_steps  # (only once a run steps: a run that fails before needs
    # none of it)
    t0, h, n_steps, stop = time_base
    if compiled_steps.usable(exchange.components, observers):
        steps = compiled_steps.CompiledSteps(exchange.plan, exchange.components,
                                             exchange.values, recorder, algorithm)
        return lambda k0, k1: steps.advance(k0, k1, time_base, interrupt.flag)
    step = Scheduled(exchange, algorithm).step

    def advance(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            if interrupt.requested:
                raise KeyboardInterrupt
            step(t0 + k * h, h, recorder.due(k))
            end = stop if k + 1 == n_steps else t0 + (k + 1) * h
            for observer in observers:
                observer.step_complete(k, end)
    return advance
