"""What a run is wired from, checked before anything runs: the time base, the start
values, which value references are read, set and recorded (`Plan`), and the calls of one
communication step of each algorithm (`schedule`)."""
from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple

import numpy as np

from .catalog import did_you_mean
from .checks import ValueCheckError, checked_value
from .errors import UsageError
from .inputs import SSV_TYPES, resolved
from .scenario import ALGORITHMS, ManipulatedTable, Scenario
from .system import SystemSpec

NUMERIC = ("Real", "Integer", "Boolean")
CAST = {"Real": float, "Integer": int, "Boolean": bool}
#: the calls of a communication step on one component: set its inputs, step, get its outputs
SET, DO_STEP, GET = range(3)


class ConfigurationError(UsageError):
    """The run cannot start: bad step, unknown variable, unparsable value, bad FMU."""


def known_algorithm(algorithm: str) -> str:
    """``algorithm``, if it is one of `cosim.scenario.ALGORITHMS`."""
    if algorithm not in ALGORITHMS:
        raise ConfigurationError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    return algorithm


def schedule(algorithm: str, order: list[str]) -> list[tuple[str, int]]:
    """The calls of one communication step of ``algorithm`` on the components in system
    ``order``, as (component, `SET` | `DO_STEP` | `GET`) in the order they are made: the
    table the compiled loop runs (`cosim.compiled_steps`) and the Python loop makes
    (`cosim.algorithms.Scheduled`). Gauss-Seidel: one component after the other, each on
    the newest outputs of those before it; Jacobi: all inputs at t, then all steps, then
    all outputs (every connection lags one step)."""
    calls = (SET, DO_STEP, GET)
    if known_algorithm(algorithm) == "jacobi":
        return [(c, call) for call in calls for c in order]
    return [(c, call) for c in order for call in calls]


def parse_value(variable: Any, text: Any, where: str) -> Any:
    """A value for an FMI variable from text (or a TOML value), checked against its type,
    range and choices (`cosim.checks.checked_value`)."""
    try:
        return checked_value(variable, text, where)
    except ValueCheckError as error:
        raise ConfigurationError(str(error)) from None


def split_name(name: str, components: dict[str, Any], where: str) -> tuple[str, Any]:
    """(component, model variable) of 'component.variable'; an unknown one is named with
    the nearest known names."""
    comp, dot, var = name.partition(".")
    known = [f"{c}.{v}" for c, component in components.items() for v in component.variables]
    if not dot or comp not in components:
        raise ConfigurationError(f"{where}: {name!r} is not 'component.variable' of the system "
                                 f"(components: {', '.join(components)})"
                                 f"{did_you_mean(name, known)}")
    variable = components[comp].variables.get(var)
    if variable is None:
        raise ConfigurationError(f"{where}: {comp} has no variable {var!r}"
                                 f"{did_you_mean(name, known)}")
    return comp, variable


def step_count(start: float, stop: float, step: float) -> int:
    """The number of whole steps of ``step`` s from ``start`` to ``stop``."""
    if not (math.isfinite(step) and step > 0):
        raise ConfigurationError(f"step must be a positive number of seconds, got {step!r}")
    if not (math.isfinite(stop) and stop > start):
        raise ConfigurationError(f"stop time {stop!r} must lie after the start time {start}")
    n = round((stop - start) / step)
    if n < 1 or abs(n * step - (stop - start)) > 1e-9 * max(1.0, abs(stop)):
        raise ConfigurationError(f"step {step} s does not divide the run from {start} s to "
                                 f"{stop} s into whole steps")
    return n


def steps_per_output(interval: float | None, h: float) -> int:
    """Communication steps per recorded point for an output interval (s)."""
    if interval is None:
        return 1
    ratio = interval / h if math.isfinite(interval) and interval > 0 else 0.0
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * ratio:
        raise ConfigurationError(f"output interval {interval!r} s must be a positive integer "
                                 f"multiple of the communication step {h!r} s")
    return n


class GivenValue(NamedTuple):
    """A value a run sets in initialization mode, and where it was given."""

    where: str  # what error messages put before the name: "system parameter ", "override "
    name: str  # "component.variable"
    value: Any  # text or a TOML value
    entry: Any  # the parameter file's entry (its type and unit), else None


def given_values(system: SystemSpec | None, scenario: Scenario,
                 overrides: Mapping[str, Any] | None = None) -> list[GivenValue]:
    """Every value a run of ``scenario`` sets in initialization mode, unchecked, in the
    order it sets them (a later one of a name wins): the system file's bindings (of
    ``system``, if given), the scenario's parameters, its parameter file's, then
    ``overrides``."""
    given = [GivenValue("system parameter ", f"{spec.name}.{name}", text, None)
             for spec in (system.components if system else []) for name, text in
             spec.parameters.items()]
    given += [GivenValue("scenario parameter ", name, value, None)
              for name, value in scenario.parameters.items()]
    given += [GivenValue(f"{p.where}: ", p.name, p.value, p) for p in scenario.file_parameters]
    given += [GivenValue("override ", name, value, None)
              for name, value in (overrides or {}).items()]
    return given


def start_values(system: SystemSpec, scenario: Scenario, overrides: dict[str, Any],
                 components: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per component, the values set in initialization mode (`given_values`), each
    checked against the model description."""
    values: dict[str, dict[str, Any]] = {spec.name: {} for spec in system.components}
    for given in given_values(system, scenario, overrides):
        where = f"{given.where}{given.name}"
        comp, var = split_name(given.name, components, where)
        if var.causality not in ("parameter", "input"):
            raise ConfigurationError(f"{where} is a {var.causality}; only parameters and "
                                     f"inputs take values")
        if given.entry is not None:
            _check_file_type(given.entry, var, where)
        values[comp][var.name] = parse_value(var, given.value, where)
    return values


def _check_file_type(parameter: Any, variable: Any, where: str) -> None:
    """A parameter file's value is of the variable's type (and unit, if it names one)."""
    if variable.type not in SSV_TYPES[parameter.type]:
        raise ConfigurationError(f"{where}: ssv:{parameter.type} given for the {variable.type} "
                                 f"variable")
    if parameter.unit is not None and parameter.unit != (variable.unit or ""):
        raise ConfigurationError(f"{where}: unit {parameter.unit!r} given, the variable's is "
                                 f"{variable.unit or 'none'!r}")


def default_record(order: list[str], components: dict[str, Any]) -> list[str]:
    """Every numeric output of every component, in system order."""
    return [f"{c}.{v.name}" for c in order for v in components[c].variables.values()
            if v.causality == "output" and v.type in NUMERIC]


def _by_type() -> dict[str, list]:
    return {t: [] for t in NUMERIC}


class Plan:
    """Value references and index maps of a run, computed once before the loop.

    - ``out_refs[c][type]``: the outputs of c read each step; the first
      ``linked[c][type]`` of them feed connections (read at every step), the rest are only
      recorded (read only at the points that are recorded).
    - ``inputs[c][type]``: (value reference, source component, index into the source's
      ``out_refs``) per connected input; ``tables[c][type]``: (value reference, scenario
      input table) per scheduled input. In a run that takes manipulations (the scenario's
      ``manipulations`` is not None) every unconnected numeric input has a
      `ManipulatedTable` over its scenario table or its start value (``starts``).
    - ``names``, ``units``: the recorded columns ("time" first); ``columns[c][type]`` =
      (column numbers, indices into ``out_refs[c][type]``).
    """

    def __init__(self, order: list[str], components: dict[str, Any], system: SystemSpec,
                 scenario: Scenario, record: list[str],
                 starts: dict[str, dict[str, Any]] | None = None) -> None:
        self.order = order
        recorded = [self._recorded(name, components) for name in record]
        self.outputs: dict[str, dict[str, list]] = {c: _by_type() for c in order}
        self._add_outputs((c.start_component, components[c.start_component]
                           .variables[c.start_variable]) for c in system.connections)
        self.linked = {c: {t: len(vs) for t, vs in types.items()}
                       for c, types in self.outputs.items()}
        self._add_outputs(recorded)
        self.out_refs = {c: {t: [v.valueReference for v in vs] for t, vs in types.items()}
                         for c, types in self.outputs.items()}
        self.position = {(c, v.name): (t, i) for c in order
                         for t, vs in self.outputs[c].items() for i, v in enumerate(vs)}
        self.inputs: dict[str, dict[str, list]] = {c: _by_type() for c in order}
        for conn in system.connections:
            var = components[conn.end_component].variables[conn.end_variable]
            type_, index = self.position[(conn.start_component, conn.start_variable)]
            self.inputs[conn.end_component][type_].append(
                (var.valueReference, conn.start_component, index))
        self.tables = self._tables(system, scenario, components)
        self.manipulated: dict[str, ManipulatedTable] = {}  # by "component.variable"
        if scenario.manipulations is not None:
            self._manipulated(system, scenario, components, starts or {})
        self.names, self.units = ["time"], ["s"]
        self.columns = self._columns(record, recorded)

    @staticmethod
    def _recorded(name: str, components: dict[str, Any]) -> tuple[str, Any]:
        comp, var = split_name(name, components, f"recorded variable {name}")
        if var.causality != "output" or var.type not in NUMERIC:
            raise ConfigurationError(f"recorded variable {name} must be a numeric output")
        return comp, var

    def _add_outputs(self, outputs: Any) -> None:
        for comp, var in outputs:
            if var not in self.outputs[comp][var.type]:
                self.outputs[comp][var.type].append(var)

    def _tables(self, system: SystemSpec, scenario: Scenario, components: dict[str, Any]
                ) -> dict[str, dict[str, list]]:
        connected = {(c.end_component, c.end_variable) for c in system.connections}
        tables: dict[str, dict[str, list]] = {c: _by_type() for c in self.order}
        for table in scenario.inputs:
            comp, var = split_name(table.variable, components, "scenario input")
            if var.causality != "input" or var.type not in NUMERIC:
                raise ConfigurationError(f"scenario input {table.variable} must be a numeric "
                                         f"input (it is a {var.type} {var.causality})")
            if (comp, var.name) in connected:
                raise ConfigurationError(f"scenario input {table.variable} is already fed by a "
                                         f"connection")
            for k, value in enumerate(table.value):
                parse_value(var, value, f"{scenario.input_file} line {table.lines[k]}, "
                            f"{table.variable}" if table.lines else f"scenario input "
                            f"{table.variable} at t={table.time[k]:g} s")
            tables[comp][var.type].append((var.valueReference, resolved(table, var)))
        return tables

    def _manipulated(self, system: SystemSpec, scenario: Scenario,
                     components: dict[str, Any], starts: dict[str, dict[str, Any]]) -> None:
        """Every unconnected numeric input fed from a `ManipulatedTable`, the scenario's
        manipulations added (each checked as a value of its input)."""
        connected = {(c.end_component, c.end_variable) for c in system.connections}
        by_name: dict[str, ManipulatedTable] = {}
        for comp in self.order:
            for var in components[comp].variables.values():
                if (var.causality != "input" or var.type not in NUMERIC
                        or (comp, var.name) in connected):
                    continue
                name = f"{comp}.{var.name}"
                scheduled = self.tables[comp][var.type]
                base = next((table for ref, table in scheduled
                             if ref == var.valueReference), None)
                start = starts.get(comp, {}).get(var.name)
                if start is None:
                    start = parse_value(var, var.start if var.start is not None else 0,
                                        f"start value of {name}")
                by_name[name] = ManipulatedTable(name, base, start)
                self.tables[comp][var.type] = [
                    entry for entry in scheduled if entry[0] != var.valueReference
                ] + [(var.valueReference, by_name[name])]
        for m in scenario.manipulations or ():
            if m.variable not in by_name:
                raise ConfigurationError(f"manipulation of {m.variable} at t={m.time:g} s: "
                                         f"not an unconnected input of the system")
            _, var = split_name(m.variable, components, "manipulation")
            by_name[m.variable].add(m.time, parse_value(
                var, m.value, f"manipulation of {m.variable} at t={m.time:g} s"), m.source)
        self.manipulated = by_name

    def _columns(self, record: list[str], recorded: list[tuple[str, Any]]
                 ) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
        picks: dict[tuple[str, str], tuple[list, list]] = {}
        for name, (comp, var) in zip(record, recorded):
            type_, index = self.position[(comp, var.name)]
            cols, idx = picks.setdefault((comp, type_), ([], []))
            cols.append(len(self.names))
            idx.append(index)
            self.names.append(name)
            self.units.append(var.unit or ("1" if var.type == "Real" else ""))
        columns: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        for (comp, type_), (cols, idx) in picks.items():
            columns.setdefault(comp, {})[type_] = (np.array(cols), np.array(idx))
        return columns

    def check_plot(self, plot: Any, components: dict[str, Any]) -> None:
        """Every variable to plot (a name, or a list of names for one axis) is recorded."""
        for entry in plot:
            for name in entry if isinstance(entry, (list, tuple)) else [entry]:
                if not isinstance(name, str):
                    raise ConfigurationError(f"plot: {name!r} is not a variable name")
                if name in self.names:
                    continue
                _, var = split_name(name, components, f"plot variable {name}")
                if var.causality != "output" or var.type not in NUMERIC:
                    raise ConfigurationError(f"plot variable {name} is a {var.type} "
                                             f"{var.causality}; only numeric outputs are "
                                             f"recorded")
                raise ConfigurationError(f"plot variable {name} is not in the record list")
