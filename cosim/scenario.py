"""Scenario files: what to run, for how long, with which parameter overrides and inputs.

A scenario is a TOML file::

    description = "z step 0 -> 1 mm (paper VI.A, Fig. 7)"
    stop_time = 1.0            # s
    step = 0.001               # s, communication step
    algorithm = "gauss-seidel" # or "jacobi"
    system = "system"          # optional: system folder/.ssd/.ssp, relative to this file's
                               # folder's parent; default: the product system
    base = "z-step"            # optional: start from another scenario (its keys, merged
                               # parameters) and change what this file says
    input_file = "signals.csv" # optional: input tables from a CSV (cosim.inputs), paths
    parameters_file = "set.ssv"  # and an SSP parameter set; relative to this file
    [parameters]               # overrides of FMU parameters, "component.variable" = value
    "plant.magnet_model" = 1   # an Integer choice: 0 = linear, 1 = nonlinear (its
                               # description in the modelDescription lists the values)
    [[inputs]]                 # time tables for unconnected FMU inputs
    variable = "controller.z_ref"
    time = [0.0, 0.2]          # s, increasing
    value = [0.0, 0.001]
    interpolation = "hold"     # "hold" (default) or "linear"
    manipulations = [          # optional: input changes, each from its time on (a live
      { time = 1.2, variable = "plant.payload_mass", value = 20.0 },   # session's record,
    ]                          # `cosim.realtime`); given (even empty), every unconnected
                               # input is fed from a table, as in a live session
    end_time = 2.5             # optional: end at this communication point of the time base
                               # of stop_time (a live session stopped there)
    [output]
    plot = [["plant.x"], "plant.z", "plant.d[1]"]   # variables of the PNG: a list is one
                                                     # axis, names of one unit share one
    record = []                        # default: every numeric output
    interval = 0.01                    # optional: record every 0.01 s (default: every step)

Inputs are set at each communication point t_k for the step that starts there; before
the first table time the first value holds, after the last the last. The input file's
tables replace the [[inputs]] of the same variables. Parameter values: the scenario's
[parameters], then the parameter file's, then the run's overrides (each later one wins).
"""
from __future__ import annotations

import bisect
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from .catalog import did_you_mean
from .errors import UsageError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENARIOS = Path(__file__).resolve().parent / "scenarios"
ALGORITHMS = ("gauss-seidel", "jacobi")
FILE_KEYS = {"input_file", "parameters_file"}


class ScenarioError(UsageError):
    """A scenario is unknown or its file is malformed."""


@dataclass(frozen=True)
class InputTable:
    """A time table for one FMU input, "component.variable": "hold" or "linear"; an input
    file's tables say "auto" until the master resolves them for the variable
    (`cosim.inputs.resolved`); their times may repeat (a step: the later value from then
    on)."""

    variable: str
    time: tuple[float, ...]
    value: tuple[float, ...]
    interpolation: str = "hold"
    #: the line of each value in its input file (`cosim.inputs`), for errors
    lines: tuple[int, ...] = field(default=(), compare=False)

    def at(self, t: float) -> float:
        """The value at time t (held or linearly interpolated, constant outside)."""
        k = bisect.bisect_right(self.time, t) - 1
        if k < 0:
            return self.value[0]
        if k >= len(self.time) - 1 or self.interpolation == "hold":
            return self.value[k]
        t0, t1 = self.time[k], self.time[k + 1]
        v0, v1 = self.value[k], self.value[k + 1]
        return v0 + (v1 - v0) * (t - t0) / (t1 - t0)


@dataclass(frozen=True)
class Manipulation:
    """An input changed while a run goes on: ``value`` from the communication point
    ``time`` (s) on, until the next change of the same input."""

    time: float
    variable: str  # "component.variable"
    value: Any
    source: str = "scenario"  # who asked for it: "api", "page", ...


class ManipulatedTable:
    """An input's signal in a run that takes manipulations: its scenario table, or else
    its start value, until its first manipulation; then each manipulated value from its
    time on (a later one at the same time wins)."""

    def __init__(self, variable: str, base: InputTable | None, start: Any) -> None:
        self.variable, self.base, self.start = variable, base, start
        self.times: list[float] = []
        self.values: list[Any] = []
        self.sources: list[str] = []

    def add(self, time: float, value: Any, source: str = "scenario") -> None:
        """``value`` from ``time`` (s, not before the last change) on."""
        self.times.append(time)
        self.values.append(value)
        self.sources.append(source)

    def changes(self) -> list[Manipulation]:
        """The changes added, in time order."""
        return [Manipulation(t, self.variable, v, s)
                for t, v, s in zip(self.times, self.values, self.sources)]

    def at(self, t: float) -> Any:
        k = bisect.bisect_right(self.times, t) - 1
        if k >= 0:
            return self.values[k]
        return self.base.at(t) if self.base is not None else self.start


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file."""

    name: str
    path: Path
    description: str
    stop_time: float
    step: float
    start_time: float = 0.0
    algorithm: str = "gauss-seidel"
    system: Path | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    inputs: tuple[InputTable, ...] = ()
    plot: tuple[str, ...] = ()
    record: tuple[str, ...] = ()
    input_file: Path | None = None
    parameters_file: Path | None = None
    file_parameters: tuple[Any, ...] = ()  # `cosim.inputs.FileParameter`s
    #: None: inputs only from tables; a tuple (even empty): every unconnected input is fed
    #: from a `ManipulatedTable`, these changes applied
    manipulations: tuple[Manipulation, ...] | None = None
    end_time: float | None = None  # s, a communication point before stop_time
    output_interval: float | None = None  # s, record every output_interval

    def with_files(self, input_file: str | Path | None = None,
                   parameters_file: str | Path | None = None) -> "Scenario":
        """This scenario with an input file (CSV) and/or a parameter file (.ssv) instead
        of its own; paths relative to the working folder."""
        from .inputs import read_input_file, read_parameter_file

        changes: dict[str, Any] = {}
        if input_file is not None:
            path = Path(input_file).resolve()
            tables = read_input_file(path)
            named = {t.variable for t in tables}
            changes.update(input_file=path, inputs=tuple(
                t for t in self.inputs if t.variable not in named) + tables)
        if parameters_file is not None:
            path = Path(parameters_file).resolve()
            changes.update(parameters_file=path, file_parameters=read_parameter_file(path))
        return replace(self, **changes)


def described(folder: Path, load: Callable[[Path], Any], error: type[Exception]
              ) -> list[tuple[str, str]]:
    """(name, description) of the TOML files in the folder, loaded by ``load``; a file
    that raises ``error`` is described as broken."""
    out = []
    for path in sorted(folder.glob("*.toml")):
        try:
            out.append((path.stem, load(path).description))
        except error as problem:
            out.append((path.stem, f"(broken: {problem})"))
    return out


def list_scenarios(folder: Path = SCENARIOS) -> list[tuple[str, str]]:
    """(name, description) of the scenarios in the folder."""
    return described(folder, load_scenario, ScenarioError)


def _number(name: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{name} must be > 0, got {value!r}")
    return float(value)


def read_toml(name_or_path: str | Path, folder: Path, kind: str, error: type[Exception]
              ) -> tuple[Path, dict[str, Any]]:
    """The path and contents of a TOML file named (a file in ``folder``) or given by path;
    ``error`` naming the problem (for a name: the known ones)."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = folder / f"{name_or_path}.toml"
        if not path.is_file():
            names = sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []
            raise error(f"unknown {kind} {str(name_or_path)!r}; known: {', '.join(names)}"
                        f"{did_you_mean(str(name_or_path), names)}")
    if not path.is_file():
        raise error(f"no {kind} file at {path}")
    try:
        return path, tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as problem:
        raise error(f"{path} is not valid TOML: {problem}") from None


def load_scenario(name_or_path: str | Path, folder: Path = SCENARIOS) -> Scenario:
    """A scenario by name (a file in `folder`) or by path."""
    path, data = read_toml(name_or_path, folder, "scenario", ScenarioError)
    if "base" in data:  # inherit: this file's keys replace the base's, parameters merge
        base = load_scenario(data.pop("base"), folder)
        _, inherited = read_toml(base.path, folder, "scenario", ScenarioError)
        inherited.pop("base", None)
        for key in FILE_KEYS.intersection(inherited):  # relative to the base's file
            inherited[key] = str(base.path.parent / str(inherited[key]))
        parameters = {**inherited.get("parameters", {}), **data.get("parameters", {})}
        data = {**inherited, **data, "parameters": parameters}
    known_keys = {"description", "stop_time", "step", "start_time", "algorithm", "system",
                  "parameters", "inputs", "output", "manipulations", "end_time", *FILE_KEYS}
    unknown = sorted(set(data) - known_keys)
    if unknown:
        raise ScenarioError(f"{path}: unknown key(s) {', '.join(unknown)}")
    where = f"{path.name}:"
    for required in ("stop_time", "step"):
        if required not in data:
            raise ScenarioError(f"{where} missing {required}")
    algorithm = data.get("algorithm", "gauss-seidel")
    if algorithm not in ALGORITHMS:
        raise ScenarioError(f"{where} algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    inputs = _input_tables(where, data.get("inputs", []))
    output = data.get("output", {})
    interval = output.get("interval")
    end_time = data.get("end_time")
    system = data.get("system")
    scenario = Scenario(
        name=path.stem, path=path, description=str(data.get("description", "")),
        stop_time=_number(f"{where} stop_time", data["stop_time"], positive=True),
        step=_number(f"{where} step", data["step"], positive=True),
        start_time=_number(f"{where} start_time", data.get("start_time", 0.0)),
        algorithm=algorithm,
        system=(path.parent.parent / system).resolve() if system else None,
        parameters=dict(data.get("parameters", {})), inputs=tuple(inputs),
        plot=tuple(output.get("plot", ())),
        record=tuple(output.get("record", ())),
        manipulations=_manipulations(where, data["manipulations"]) if "manipulations" in data
        else None,
        end_time=None if end_time is None else _number(f"{where} end_time", end_time),
        output_interval=None if interval is None else _number(f"{where} output.interval",
                                                              interval, positive=True))
    files = {key: path.parent / str(data[key]) for key in FILE_KEYS.intersection(data)}
    return scenario.with_files(**files) if files else scenario


def _input_tables(where: str, tables: Any) -> list[InputTable]:
    """The ``[[inputs]]`` time tables."""
    inputs = []
    for i, table in enumerate(tables):
        label = f"{where} inputs[{i}]"
        if not isinstance(table, dict) or "variable" not in table:
            raise ScenarioError(f"{label} needs a variable")
        times = [_number(f"{label}.time", t) for t in table.get("time", [])]
        values = table.get("value", [])
        if not times or len(times) != len(values):
            raise ScenarioError(f"{label} ({table['variable']}) needs time and value lists of the "
                                f"same, non-zero length")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ScenarioError(f"{label} ({table['variable']}): times must increase")
        interpolation = table.get("interpolation", "hold")
        if interpolation not in ("hold", "linear"):
            raise ScenarioError(f"{label}: interpolation must be 'hold' or 'linear'")
        values = [v if isinstance(v, bool) else _number(f"{label}.value", v) for v in values]
        inputs.append(InputTable(str(table["variable"]), tuple(times), tuple(values),
                                 interpolation))
    return inputs


def _manipulations(where: str, entries: Any) -> tuple[Manipulation, ...]:
    """``manipulations = [{ time, variable, value }, ...]``, in time order."""
    if not isinstance(entries, list):
        raise ScenarioError(f"{where} manipulations must be a list of {{ time, variable, "
                            f"value }} tables")
    out: list[Manipulation] = []
    for i, entry in enumerate(entries):
        label = f"{where} manipulations[{i}]"
        if not isinstance(entry, dict) or set(entry) - {"time", "variable", "value",
                                                        "source"} or not {
                "time", "variable", "value"} <= set(entry):
            raise ScenarioError(f"{label} needs time, variable and value (and nothing else "
                                f"but source)")
        time = _number(f"{label}.time", entry["time"])
        if out and time < out[-1].time:
            raise ScenarioError(f"{label}: times must not decrease ({time:g} s after "
                                f"{out[-1].time:g} s)")
        value = entry["value"]
        if not isinstance(value, (bool, int, float, str)):
            raise ScenarioError(f"{label}.value must be a number, a Boolean or a name")
        out.append(Manipulation(time, str(entry["variable"]), value,
                                str(entry.get("source", "scenario"))))
    return tuple(out)
