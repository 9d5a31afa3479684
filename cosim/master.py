"""The fixed-step co-simulation master: any FMI 2.0 CS FMUs described by an SSP system.

One straight sequence (as in FMPy's custom-input example): load and check, names to
value references once, instantiate, initialize, loop, terminate in `finally`.

- Time is an integer step counter: t_k = t0 + k h with h = (stop - t0) / n, so the last
  step lands on the stop time exactly. Row 0 holds the initial values at t0.
- Initialization: parameters (system bindings, then overrides) and scenario inputs in
  initialization mode; each component leaves initialization in system order and its
  outputs are passed to the connected inputs at once, so later components start from
  their predecessors' initial outputs. Before the first step all outputs are passed on.
- Gauss-Seidel: components step in system order, each on the newest outputs of the
  others (a component after its source sees the source's outputs of t_{k+1}, so a
  controller after the plant acts on the plant's outputs of the same communication
  point; one before it lags one step). Jacobi: all inputs are taken at t_k, then all
  components step; every connection lags one step (what libcosim does).
- Scenario inputs are set at t_k for the step that starts there.
- Status: warnings are logged and the run goes on; discard, error or fatal stop the
  run at the last complete communication point, with the FMU's name, the time and its
  last log lines; a failed instance is not called again. The rows so far are kept.
- Ctrl-C: from loading the FMUs to freeing them, SIGINT is held (`held_interrupts`): it
  stops the run at the next communication point (or between the initialization calls)
  with status "interrupted". Python FMUs (pythonfmu) run their code in this interpreter,
  so a KeyboardInterrupt raised inside one would come back as the FMU's fatal status; a
  second Ctrl-C still raises at once (a hung FMU), and whatever fails after a Ctrl-C is
  reported as "interrupted", never blamed on an FMU.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import platform
import signal
import sys
import threading
import time as clock
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from .fmu import Component, FmuError, KeptInstances
from .scenario import ALGORITHMS, Scenario
from .system import SystemSpec, check_connections

log = logging.getLogger("cosim")
NUMERIC = ("Real", "Integer", "Boolean")
CAST = {"Real": float, "Integer": int, "Boolean": bool}


class ConfigurationError(ValueError):
    """The run cannot start: bad step, unknown variable, unparsable value, bad FMU."""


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


class Interrupt:
    """What Ctrl-C did while SIGINT was held (see `held_interrupts`)."""

    def __init__(self) -> None:
        self.requested = False
        self.escalate = True  # a second Ctrl-C raises at once; off while cleaning up

    def handle(self, signum: int, frame: Any) -> None:
        if self.requested and self.escalate:
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        """Raise KeyboardInterrupt here, at a safe point, if Ctrl-C was pressed."""
        if self.requested:
            raise KeyboardInterrupt


_HELD: list[Interrupt] = []


@contextmanager
def held_interrupts() -> Iterator[Interrupt]:
    """Hold SIGINT: the first Ctrl-C only sets ``requested`` (see `Interrupt`).

    Nested uses share the outermost holder. Off the main thread, or when the program has
    its own SIGINT handler, nothing is held and KeyboardInterrupt behaves as usual.
    """
    if _HELD:
        yield _HELD[-1]
        return
    interrupt = Interrupt()
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield interrupt
        return
    unraisable = sys.unraisablehook

    def swallow(info: Any) -> None:
        # a KeyboardInterrupt raised in a ctypes callback (the FMU logger) cannot
        # propagate; ctypes would print it as a traceback
        if isinstance(info.exc_value, KeyboardInterrupt):
            interrupt.requested = True
        else:
            unraisable(info)

    previous = signal.signal(signal.SIGINT, interrupt.handle)
    sys.unraisablehook = swallow
    _HELD.append(interrupt)
    try:
        yield interrupt
    finally:
        _HELD.pop()
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = unraisable


def parse_value(variable: Any, text: Any, where: str) -> Any:
    """A value for an FMI variable from text (or a TOML value), checked against its type."""
    try:
        if variable.type == "Real":
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if variable.type in ("Integer", "Enumeration"):
            if isinstance(text, float) and not text.is_integer():
                raise ValueError
            return int(text)
        if variable.type == "Boolean":
            if isinstance(text, bool):
                return text
            lowered = str(text).strip().lower()
            if lowered in ("true", "1"):
                return True
            if lowered in ("false", "0"):
                return False
            raise ValueError
        return str(text)
    except (TypeError, ValueError):
        described = f" ({variable.description})" if variable.description else ""
        raise ConfigurationError(f"{where}: {text!r} is not a valid {variable.type} "
                                 f"value{described}") from None


def _split(name: str, components: dict[str, Component], where: str) -> tuple[str, Any]:
    comp, dot, var = name.partition(".")
    if not dot or comp not in components:
        raise ConfigurationError(f"{where}: {name!r} is not 'component.variable' of the system "
                                 f"(components: {', '.join(components)})")
    variable = components[comp].variables.get(var)
    if variable is None:
        raise ConfigurationError(f"{where}: {comp} has no variable {var!r}")
    return comp, variable


def _step_count(start: float, stop: float, step: float) -> int:
    if not (math.isfinite(step) and step > 0):
        raise ConfigurationError(f"step must be a positive number of seconds, got {step!r}")
    if not (math.isfinite(stop) and stop > start):
        raise ConfigurationError(f"stop time {stop!r} must lie after the start time {start}")
    n = round((stop - start) / step)
    if n < 1 or abs(n * step - (stop - start)) > 1e-9 * max(1.0, abs(stop)):
        raise ConfigurationError(f"step {step} s does not divide the run from {start} s to "
                                 f"{stop} s into whole steps")
    return n


class _Plan:
    """Value references and index maps, computed once before the loop."""

    def __init__(self, order: list[str], components: dict[str, Component],
                 system: SystemSpec, scenario: Scenario, record: list[str]) -> None:
        self.order = order
        # the outputs read: first those connections feed on, then those only recorded (read
        # only at the points that are recorded)
        fed = [(c.start_component, components[c.start_component].variables[c.start_variable])
               for c in system.connections]
        recorded = []
        for name in record:
            comp, var = _split(name, components, f"recorded variable {name}")
            if var.causality != "output" or var.type not in NUMERIC:
                raise ConfigurationError(f"recorded variable {name} must be a numeric output")
            recorded.append((comp, var))
        self.outputs: dict[str, dict[str, list]] = {c: {t: [] for t in NUMERIC} for c in order}

        def add(outputs: list[tuple[str, Any]]) -> None:
            for comp, var in outputs:
                if var not in self.outputs[comp][var.type]:
                    self.outputs[comp][var.type].append(var)
        add(fed)
        #: per component and type: the first this many outputs read feed connections
        self.linked = {c: {t: len(vs) for t, vs in types.items()}
                       for c, types in self.outputs.items()}
        add(recorded)
        self.out_refs = {c: {t: [v.valueReference for v in vs] for t, vs in types.items()}
                         for c, types in self.outputs.items()}
        position = {(c, v.name): (t, i) for c in order for t, vs in self.outputs[c].items()
                    for i, v in enumerate(vs)}
        self.inputs: dict[str, dict[str, list]] = {c: {t: [] for t in NUMERIC} for c in order}
        for conn in system.connections:
            var = components[conn.end_component].variables[conn.end_variable]
            type_, index = position[(conn.start_component, conn.start_variable)]
            self.inputs[conn.end_component][type_].append(
                (var.valueReference, conn.start_component, index))
        connected = {(c.end_component, c.end_variable) for c in system.connections}
        self.tables: dict[str, dict[str, list]] = {c: {t: [] for t in NUMERIC} for c in order}
        for table in scenario.inputs:
            comp, var = _split(table.variable, components, "scenario input")
            if var.causality != "input" or var.type not in NUMERIC:
                raise ConfigurationError(f"scenario input {table.variable} must be a numeric "
                                         f"input (it is a {var.type} {var.causality})")
            if (comp, var.name) in connected:
                raise ConfigurationError(f"scenario input {table.variable} is already fed by a "
                                         f"connection")
            for value in table.value:
                parse_value(var, value, f"scenario input {table.variable}")
            self.tables[comp][var.type].append((var.valueReference, table))
        # recorded columns: outputs come from the values read each step
        self.columns: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        self.names, self.units = ["time"], ["s"]
        picks: dict[tuple[str, str], tuple[list, list]] = {}
        for name, (comp, var) in zip(record, recorded):
            type_, index = position[(comp, var.name)]
            cols, idx = picks.setdefault((comp, type_), ([], []))
            cols.append(len(self.names))
            idx.append(index)
            self.names.append(name)
            self.units.append(var.unit or ("1" if var.type == "Real" else ""))
        for (comp, type_), (cols, idx) in picks.items():
            self.columns.setdefault(comp, {})[type_] = (np.array(cols), np.array(idx))


def _check_plot(plot: Any, plan: _Plan, components: dict[str, Component]) -> None:
    """Every variable to plot (a name, or a list of names for one axis) is recorded."""
    for entry in plot:
        for name in entry if isinstance(entry, (list, tuple)) else [entry]:
            if not isinstance(name, str):
                raise ConfigurationError(f"plot: {name!r} is not a variable name")
            if name in plan.names:
                continue
            _, var = _split(name, components, f"plot variable {name}")
            if var.causality != "output" or var.type not in NUMERIC:
                raise ConfigurationError(f"plot variable {name} is a {var.type} {var.causality}; "
                                         f"only numeric outputs are recorded")
            raise ConfigurationError(f"plot variable {name} is not in the record list")


def _steps_per_output(interval: float | None, h: float) -> int:
    """Communication steps per recorded point for an output interval (s)."""
    if interval is None:
        return 1
    ratio = interval / h if math.isfinite(interval) and interval > 0 else 0.0
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ConfigurationError(f"output interval {interval!r} s must be a positive integer "
                                 f"multiple of the communication step {h!r} s")
    return n


def simulate(system: SystemSpec, scenario: Scenario, *, overrides: dict[str, Any] | None = None,
             step: float | None = None, stop_time: float | None = None,
             algorithm: str | None = None, record: list[str] | None = None,
             plot: list | None = None, output_interval: float | None = None,
             progress: Callable[[int], Iterator] | None = None,
             instances: KeptInstances | None = None) -> RunResult:
    """Run the scenario on the system; never raises for FMU failures (see `status`).

    Raises `ConfigurationError` (and `SystemFileError`) before anything runs when the
    setup is wrong, including a name in ``plot`` that is not recorded. ``progress(n)``
    may wrap the step loop (e.g. a tqdm bar). ``output_interval`` (s, an integer
    multiple of the step) records every n-th communication point (t0, its multiples and
    the last point), not every one. Ctrl-C stops the run with status "interrupted" (see
    the module docstring). With ``instances`` the FMU instances come from there and go
    back there (reset) after the run instead of being loaded and freed.
    """
    with held_interrupts() as interrupt:
        return _simulate(system, scenario, interrupt, overrides=overrides, step=step,
                         stop_time=stop_time, algorithm=algorithm, record=record, plot=plot,
                         output_interval=output_interval, progress=progress,
                         instances=instances)


def _simulate(system: SystemSpec, scenario: Scenario, interrupt: Interrupt, *,
              overrides: dict[str, Any] | None, step: float | None, stop_time: float | None,
              algorithm: str | None, record: list[str] | None, plot: list | None,
              output_interval: float | None,
              progress: Callable[[int], Iterator] | None,
              instances: KeptInstances | None) -> RunResult:
    algorithm = algorithm or scenario.algorithm
    if algorithm not in ALGORITHMS:
        raise ConfigurationError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    h = scenario.step if step is None else step
    t0 = scenario.start_time
    stop = scenario.stop_time if stop_time is None else stop_time
    n_steps = _step_count(t0, stop, h)
    h = (stop - t0) / n_steps  # the same step, rounded so that t_n is the stop time
    every = _steps_per_output(output_interval, h)
    components: dict[str, Component] = {}

    def release() -> None:
        for c in components.values():
            if instances is None:
                c.terminate_and_free()
            else:
                instances.give_back(c)
    try:
        for spec in system.components:
            components[spec.name] = (Component(spec.source, spec.name) if instances is None
                                     else instances.take(spec.source, spec.name))
    except BaseException as error:
        release()
        if isinstance(error, FmuError):
            raise ConfigurationError(str(error)) from None
        raise
    order = [spec.name for spec in system.components]
    try:
        check_connections(system, components)
        # parameters: system bindings, then scenario, then command-line overrides
        start_values: dict[str, dict[str, Any]] = {name: {} for name in order}
        for spec in system.components:
            for var_name, text in spec.parameters.items():
                comp, var = _split(f"{spec.name}.{var_name}", components, "system parameter")
                start_values[comp][var.name] = parse_value(var, text, f"{spec.name}.{var_name}")
        for source, values in (("scenario parameter", scenario.parameters),
                               ("--param", overrides or {})):
            for name, text in values.items():
                comp, var = _split(name, components, source)
                if var.causality not in ("parameter", "input"):
                    raise ConfigurationError(f"{source} {name} is a {var.causality}; only "
                                             f"parameters and inputs take values")
                start_values[comp][var.name] = parse_value(var, text, f"{source} {name}")
        if record is None:
            record = list(scenario.record) or [
                f"{c}.{v.name}" for c in order for v in components[c].variables.values()
                if v.causality == "output" and v.type in NUMERIC]
        plan = _Plan(order, components, system, scenario, record)
        _check_plot(plot or [], plan, components)
    except BaseException:
        release()
        raise

    data = np.full((n_steps // every + 2, len(plan.names)), np.nan)
    var_names = {c: {(v.type, v.valueReference): v.name for v in components[c].variables.values()}
                 for c in order}
    values = {c: {t: [] for t in NUMERIC} for c in order}
    metadata: dict[str, Any] = {
        "scenario": scenario.name, "scenario_file": str(scenario.path),
        "system": str(system.path), "algorithm": algorithm, "step": h, "start_time": t0,
        "stop_time": stop, "output_interval": every * h,
        "overrides": {k: str(v) for k, v in (overrides or {}).items()},
        "fmus": {name: {"file": str(c.path), "guid": c.description.guid,
                        "model": c.description.modelName,
                        "generation_tool": c.description.generationTool,
                        "fmi_version": c.description.fmiVersion}
                 for name, c in components.items()},
        "python": platform.python_version(), "plot": list(scenario.plot),
    }
    rows = 0
    status, message = "completed", ""
    started = clock.perf_counter()

    readers = {c: [(t, components[c].reader(t, refs)) for t, refs in plan.out_refs[c].items()
                   if refs] for c in order}
    # between recorded points: only what the connections need (a prefix of the full list)
    link_readers = {c: [(t, components[c].reader(t, refs[:plan.linked[c][t]]))
                        for t, refs in plan.out_refs[c].items() if plan.linked[c][t]]
                    for c in order}
    writers = {c: {t: components[c].writer(t, [ref for ref, _, _ in plan.inputs[c][t]]
                                           + [ref for ref, _ in plan.tables[c][t]])
                   for t in NUMERIC} for c in order}
    steppers = {c: components[c].stepper() for c in order}

    def read(comp: str, everything: bool = True) -> None:
        for type_, reader in (readers if everything else link_readers)[comp]:
            values[comp][type_] = reader()

    # per component, the types it has inputs of: (type, writer, links, tables, cast)
    fed = {c: [(t, writers[c][t], [(src, i) for _, src, i in plan.inputs[c][t]],
                [table for _, table in plan.tables[c][t]], CAST[t])
               for t in NUMERIC if plan.inputs[c][t] or plan.tables[c][t]] for c in order}

    def feed(comp: str, t: float, ready: list[str] | None = None) -> None:
        """Set comp's inputs from its sources' outputs and its tables at t. During
        initialization (``ready`` given) only sources already initialized count."""
        if ready is None:
            for type_, write, links, tables, cast in fed[comp]:
                write([values[src][type_][i] for src, i in links]
                      + [cast(table.at(t)) for table in tables])
            return
        names = var_names[comp]
        for type_ in NUMERIC:
            links, tables = plan.inputs[comp][type_], plan.tables[comp][type_]
            components[comp].set(
                {names[type_, ref]: values[src][type_][i] for ref, src, i in links
                 if src in ready}
                | {names[type_, ref]: CAST[type_](table.at(t)) for ref, table in tables})

    # a recorded row: the value lists read last, joined, then picked into their columns
    parts = [(comp, type_) for comp, types in plan.columns.items() for type_ in types]
    offsets = np.cumsum([0] + [len(plan.out_refs[c][t]) for c, t in parts])
    columns = np.concatenate([plan.columns[c][t][0] for c, t in parts] + [[]]).astype(int)
    picks = np.concatenate([plan.columns[c][t][1] + offsets[k]
                            for k, (c, t) in enumerate(parts)] + [[]]).astype(int)

    def store(row: int, t: float) -> None:
        data[row, 0] = t
        joined: list = []
        for comp, type_ in parts:
            joined += values[comp][type_]
        data[row, columns] = np.array(joined, dtype=float)[picks]

    check = interrupt.check
    interrupt.escalate = True
    try:
        for comp in order:
            check()
            if not components[comp].instantiated:
                components[comp].instantiate()
        for comp in order:
            check()
            c = components[comp]
            c.setup(t0, stop)
            c.set(start_values[comp])
        ready: list[str] = []
        for comp in order:
            check()
            feed(comp, t0, ready)
            components[comp].exit_initialization()
            read(comp)
            ready.append(comp)
        for comp in order:
            feed(comp, t0)
        store(0, t0)
        rows = 1
        steps = progress(n_steps) if progress else range(n_steps)
        for k in steps:
            if interrupt.requested:
                raise KeyboardInterrupt
            t = t0 + k * h
            recorded = (k + 1) % every == 0 or k + 1 == n_steps
            if algorithm == "gauss-seidel":
                for comp in order:
                    feed(comp, t)
                    steppers[comp](t, h)
                    read(comp, recorded)
            else:
                for comp in order:
                    feed(comp, t)
                for comp in order:
                    steppers[comp](t, h)
                for comp in order:
                    read(comp, recorded)
            if recorded:
                store(rows, stop if k + 1 == n_steps else t0 + (k + 1) * h)
                rows += 1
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
        warnings = [f"{name}: {w}" for name, c in components.items() for w in c.warnings]
        release()
    for w in warnings[:20]:
        log.warning("%s", w)
    metadata.update(status=status, message=message, rows=rows,
                    reached_time=float(data[rows - 1, 0]) if rows else None,
                    wall_seconds=clock.perf_counter() - started, warnings=warnings[:200])
    return RunResult(status, message, plan.names, plan.units, data[:rows], metadata)
