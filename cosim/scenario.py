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
    [output]
    plot = [["plant.x"], "plant.z", "plant.d[1]"]   # variables of the PNG: a list is one
                                                     # axis, names of one unit share one
    record = []                        # default: every numeric output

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
                  "parameters", "inputs", "output", *FILE_KEYS}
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
    inputs = []
    for i, table in enumerate(data.get("inputs", [])):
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
    output = data.get("output", {})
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
        record=tuple(output.get("record", ())))
    files = {key: path.parent / str(data[key]) for key in FILE_KEYS.intersection(data)}
    return scenario.with_files(**files) if files else scenario
