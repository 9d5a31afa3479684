"""Study files: many runs of one scenario over factors, and the metrics of each run.

A study is a TOML file (the shipped ones are in `cosim/studies/`; `maglev list` names them)::

    description = "payload robustness: 0-40 kg anywhere on the platform"
    scenario = "payload-hold"   # the base scenario: a name (see `maglev list`) or a .toml
                                # path relative to this file
    stop_time = 4.0             # optional: replaces the scenario's stop time, s
    step = 0.0005               # optional: replaces the scenario's communication step, s
    design = "grid"             # "grid" (full factorial of lists and ranges), "random"
                                # (independent draws) or "lhs" (Latin hypercube)
    samples = 64                # random and lhs: number of runs
    seed = 1                    # random and lhs: seed of the draws (default 0)

    [parameters]                # fixed values for every run, "component.variable" = value
    "controller.zero_power" = true

    [factors]                   # what varies: any parameter or input start value
    "plant.payload_mass" = [0.0, 10.0, 20.0, 30.0, 40.0]          # a list of values
    "plant.payload_x" = { range = [-0.5, 0.5], num = 5 }          # num values, ends included
    "plant.k_theta" = { distribution = "uniform", low = 0.152, high = 0.168 }
    "plant.magnet_force_nominal" = { distribution = "normal", mean = 245.25, std = 4.1 }
    "plant.joint_error_amplitude" = { distribution = "truncnorm", mean = 1.5e-4,
                                      std = 7.5e-5, low = 0.0, high = 3e-4 }

    [metrics]                   # column = { metric = a name of cosim.metrics.METRICS, options }
    min_gap = { metric = "min_gap", start = 0.1 }
    z_overshoot = { metric = "overshoot", variable = "plant.z", start = 0.2, target = 0.001 }

A study whose metrics are all ``loop_margin`` (``{ metric = "loop_margin", loop = "z",
quantity = "phase_margin_deg" }``) measures loops instead (`cosim.loop_analysis`): each
run excites the loops its metrics name, from the scenario's stop time on, as declared in
``loops = "file.toml"`` (relative to the study file; default: the product's loop file).

A grid takes lists and ranges; random and lhs designs take distributions and lists (a
list is drawn from with equal chances). Latin hypercube samples come from
`scipy.stats.qmc.LatinHypercube`, mapped to each factor by its inverse distribution.
Factor values are set like `maglev run --param`: after the system's bindings and the
scenario's parameters, so a factor wins; a scenario's input table for the same variable
would set it again at t0, so a factor must not name a variable the scenario tabulates.

A run is identified by a hash of the system (its .ssd and FMU bytes), the scenario (as
parsed) and every value it sets: the same run in another sweep has the same id.

A design has at most ``max_runs`` runs (`MAX_RUNS` unless `load_study` is told
otherwise), counted from the file before anything is drawn: a grid's size is the product
of its lists' lengths and ranges' ``num``. Metric options are checked against the types
of the metric's keywords (a number where it takes a float, text for ``variable``).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError
from .metrics import METRICS, MetricError, check_options
from .scenario import (SCENARIOS, Scenario, ScenarioError, described, load_scenario,
                       read_toml)

STUDIES = Path(__file__).resolve().parent / "studies"
DESIGNS = ("grid", "random", "lhs")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "truncnorm": ("mean", "std", "low", "high")}
#: the largest design `load_study` accepts unless told otherwise (`maglev sweep --max-runs`)
MAX_RUNS = 1_000_000


class StudyError(UsageError):
    """A study is unknown or its file is malformed."""


@dataclass(frozen=True)
class Factor:
    """One varied variable: a list of values, or a distribution with its arguments."""

    variable: str
    values: tuple[Any, ...] = ()
    distribution: str = ""
    arguments: dict[str, float] = field(default_factory=dict)

    def quantile(self, u: np.ndarray) -> list[Any]:
        """Values at the probabilities ``u`` (inverse distribution; a list by index)."""
        if not self.distribution:
            return [self.values[min(int(p * len(self.values)), len(self.values) - 1)] for p in u]
        a = self.arguments
        if self.distribution == "uniform":
            x = a["low"] + u * (a["high"] - a["low"])
        elif self.distribution == "normal":
            from scipy.stats import norm
            x = norm.ppf(u, loc=a["mean"], scale=a["std"])
        else:
            x = _truncnorm(a).ppf(u)
        return [float(v) for v in x]

    def draw(self, n: int, rng: np.random.Generator) -> list[Any]:
        """n independent draws."""
        if not self.distribution:
            return [self.values[i] for i in rng.integers(len(self.values), size=n)]
        a = self.arguments
        if self.distribution == "uniform":
            x = rng.uniform(a["low"], a["high"], n)
        elif self.distribution == "normal":
            x = rng.normal(a["mean"], a["std"], n)
        else:
            x = _truncnorm(a).rvs(n, random_state=rng)
        return [float(v) for v in x]


def _truncnorm(a: dict[str, float]) -> Any:
    from scipy.stats import truncnorm
    return truncnorm((a["low"] - a["mean"]) / a["std"], (a["high"] - a["mean"]) / a["std"],
                     loc=a["mean"], scale=a["std"])


@dataclass(frozen=True)
class MetricSpec:
    """A column of the result table: a metric of `cosim.metrics.METRICS` with options."""

    column: str
    metric: str
    options: dict[str, Any]


@dataclass(frozen=True)
class Run:
    """One run of a study: its position, its id and the values it sets."""

    index: int
    run_id: str
    factors: dict[str, Any]


@dataclass(frozen=True)
class Study:
    """A parsed study file."""

    name: str
    path: Path
    description: str
    scenario: Scenario
    design: str
    factors: tuple[Factor, ...]
    metrics: tuple[MetricSpec, ...]
    parameters: dict[str, Any] = field(default_factory=dict)
    samples: int = 0
    seed: int = 0
    stop_time: float | None = None
    step: float | None = None
    loop_file: Path | None = None  # a study of loop margins: its loop file

    def values(self) -> list[dict[str, Any]]:
        """The factor values of every run, in run order."""
        names = [f.variable for f in self.factors]
        if self.design == "grid":
            return [dict(zip(names, combo))
                    for combo in itertools.product(*(f.values for f in self.factors))]
        if self.design == "random":
            rng = np.random.default_rng(self.seed)
            columns = [f.draw(self.samples, rng) for f in self.factors]
        else:
            from scipy.stats import qmc
            u = qmc.LatinHypercube(d=len(self.factors), seed=self.seed).random(self.samples)
            columns = [f.quantile(u[:, j]) for j, f in enumerate(self.factors)]
        return [dict(zip(names, row)) for row in zip(*columns)]

    def runs(self, system_digest: str) -> list[Run]:
        """Every run with its id (see the module docstring)."""
        scenario = scenario_digest(self.scenario, self.stop_time, self.step)
        if self.loop_file is not None:  # what its loops' excitation does is part of a run
            scenario = hashlib.sha256((scenario + hashlib.sha256(
                self.loop_file.read_bytes()).hexdigest()).encode()).hexdigest()
        out = []
        for index, values in enumerate(self.values()):
            settings = {**self.parameters, **values}
            out.append(Run(index, run_id(system_digest, scenario, settings), values))
        return out

    def excited_loops(self) -> list[str]:
        """The loops a study of loop margins excites, in the order its metrics name them."""
        return list(dict.fromkeys(str(m.options["loop"]) for m in self.metrics))

    def recorded(self) -> list[str]:
        """The outputs the metrics read (a run records only these)."""
        return list(dict.fromkeys(name for m in self.metrics
                                  for name in METRICS[m.metric].variables(m.options)))

    def overrides(self, run: Run) -> dict[str, Any]:
        """What the run sets, fixed parameters first."""
        return {**self.parameters, **run.factors}


def scenario_digest(scenario: Scenario, stop_time: float | None = None,
                    step: float | None = None) -> str:
    """A hash of what the scenario makes the master do (not its name or path)."""
    described = {
        "start_time": scenario.start_time,
        "stop_time": scenario.stop_time if stop_time is None else stop_time,
        "step": scenario.step if step is None else step, "algorithm": scenario.algorithm,
        "parameters": sorted((k, repr(v)) for k, v in scenario.parameters.items()),
        "inputs": [(t.variable, t.time, [repr(v) for v in t.value], t.interpolation)
                   for t in scenario.inputs],
        "record": list(scenario.record)}
    return hashlib.sha256(json.dumps(described).encode()).hexdigest()


def run_id(system_digest: str, scenario: str, settings: dict[str, Any]) -> str:
    """16 hex digits of a hash of system, scenario and the values set."""
    text = json.dumps([system_digest, scenario,
                       sorted((k, repr(v)) for k, v in settings.items())])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def list_studies(folder: Path = STUDIES) -> list[tuple[str, str]]:
    """(name, description) of the studies in the folder."""
    return described(folder, load_study, StudyError)


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StudyError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _factor(where: str, variable: str, spec: Any, design: str) -> Factor:
    if "." not in variable:
        raise StudyError(f"{where}: {variable!r} is not 'component.variable'")
    if isinstance(spec, list):
        if not spec:
            raise StudyError(f"{where}: the list of values is empty")
        for v in spec:
            if not isinstance(v, (bool, int, float, str)):
                raise StudyError(f"{where}: {v!r} is not a value")
        return Factor(variable, tuple(spec))
    if not isinstance(spec, dict) or not ({"range", "distribution"} & set(spec)):
        known = {"num", *(k for keys in DISTRIBUTIONS.values() for k in keys)}
        unknown = (f"; unknown key(s) {', '.join(sorted(set(spec) - known))}"
                   if isinstance(spec, dict) and set(spec) - known else "")
        raise StudyError(f"{where}: expected a list, {{ range = [low, high], num = N }} or "
                         f"{{ distribution = \"uniform\", ... }}, got {spec!r}{unknown}")
    if "range" in spec:
        return _range_factor(where, variable, spec, design)
    return _distribution_factor(where, variable, spec, design)


def _range_num(where: str, spec: dict, design: str) -> int:
    """A range's ``num``, checked (the range's ends are checked when it is built)."""
    if design != "grid":
        raise StudyError(f"{where}: a range belongs to a grid design; in a {design} "
                         f"design use distribution = \"uniform\"")
    unknown = sorted(set(spec) - {"range", "num"})
    if unknown:
        raise StudyError(f"{where}: a range takes range and num; unknown {', '.join(unknown)}")
    ends, num = spec["range"], spec.get("num")
    if (not isinstance(ends, list) or len(ends) != 2 or isinstance(num, bool)
            or not isinstance(num, int) or num < 2):
        raise StudyError(f"{where}: range needs two ends and num >= 2, got {spec!r}")
    return num


def _range_factor(where: str, variable: str, spec: dict, design: str) -> Factor:
    num = _range_num(where, spec, design)
    low, high = (_number(f"{where}.range", e) for e in spec["range"])
    return Factor(variable, tuple(float(v) for v in np.linspace(low, high, num)))


def _check_size(where: str, design: str, samples: int, factors: dict[str, Any],
                max_runs: int) -> None:
    """Refuse a design of more than ``max_runs`` runs, counted from the file's specs (a
    list's length, a range's ``num``; ``samples`` for random and lhs) before any factor
    is built or anything drawn."""
    if design != "grid":
        if samples > max_runs:
            raise StudyError(f"{where}: samples = {samples} exceeds the cap of {max_runs} runs "
                             f"(max_runs)")
        return
    counts = []
    for variable, spec in factors.items():
        at = f"{where}: factor {variable}"
        if isinstance(spec, dict) and "range" in spec:
            counts.append(_range_num(at, spec, design))
            if counts[-1] > max_runs:
                raise StudyError(f"{at}: num = {counts[-1]} values alone exceed the cap of "
                                 f"{max_runs} runs (max_runs)")
        else:  # a list; what else a factor is, `_factor` refuses
            counts.append(len(spec) if isinstance(spec, list) else 1)
    size = math.prod(counts)
    if size > max_runs:
        raise StudyError(f"{where}: the grid has {' x '.join(map(str, counts))} = {size} runs, "
                         f"more than the cap of {max_runs} (max_runs)")


def _distribution_factor(where: str, variable: str, spec: dict, design: str) -> Factor:
    name = spec.get("distribution")
    if name not in DISTRIBUTIONS:
        raise StudyError(f"{where}: distribution must be one of {', '.join(DISTRIBUTIONS)}, "
                         f"got {name!r}")
    if design == "grid":
        raise StudyError(f"{where}: a distribution needs design = \"random\" or \"lhs\"")
    keys = DISTRIBUTIONS[name]
    unknown = sorted(set(spec) - {"distribution", *keys})
    missing = [k for k in keys if k not in spec]
    if unknown or missing:
        raise StudyError(f"{where}: a {name} distribution takes {', '.join(keys)}"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(unknown)}" if unknown else ""))
    arguments = {k: _number(f"{where}.{k}", spec[k]) for k in keys}
    if "std" in arguments and arguments["std"] <= 0:
        raise StudyError(f"{where}: std must be > 0")
    if "low" in arguments and not arguments["low"] < arguments["high"]:
        raise StudyError(f"{where}: low must be below high")
    return Factor(variable, (), name, arguments)


KNOWN_KEYS = {"description", "scenario", "stop_time", "step", "design", "samples", "seed",
              "parameters", "factors", "metrics", "loops"}
RESERVED_COLUMNS = {"run_id", "index", "status", "message", "wall_seconds"}


def load_study(name_or_path: str | Path, folder: Path = STUDIES,
               scenarios: Path = SCENARIOS, max_runs: int = MAX_RUNS) -> Study:
    """A study by name (a file in ``folder``) or by path; a design of more than
    ``max_runs`` runs is refused before anything is drawn."""
    path, data = read_toml(name_or_path, folder, "study", StudyError)
    where = path.name
    unknown = sorted(set(data) - KNOWN_KEYS)
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {', '.join(unknown)}")
    scenario = _study_scenario(where, path, data, scenarios)
    design, samples, seed = _design(where, data)
    factors = data.get("factors", {})
    if not isinstance(factors, dict) or not factors:
        raise StudyError(f"{where}: needs at least one factor in [factors]")
    _check_size(where, design, samples, factors, max_runs)
    parsed = tuple(_factor(f"{where}: factor {v}", v, spec, design)
                   for v, spec in factors.items())
    tabulated = {t.variable for t in scenario.inputs} & set(factors)
    if tabulated:
        raise StudyError(f"{where}: factor(s) {', '.join(sorted(tabulated))} are tabulated "
                         f"inputs of scenario {scenario.name}; the table would replace the "
                         f"factor's value at t0")
    specs = _metric_specs(where, data.get("metrics", {}), set(factors))
    stop, step = data.get("stop_time"), data.get("step")
    for key, value in (("stop_time", stop), ("step", step)):
        if value is not None and _number(f"{where}: {key}", value) <= 0:
            raise StudyError(f"{where}: {key} must be > 0, got {value!r}")
    return Study(
        name=path.stem, path=path, description=str(data.get("description", "")),
        scenario=scenario, design=design, factors=parsed, metrics=tuple(specs),
        parameters=dict(data.get("parameters", {})), samples=samples if design != "grid" else 0,
        seed=seed, stop_time=None if stop is None else float(stop),
        step=None if step is None else float(step),
        loop_file=_loop_file(where, path, data, specs))


def _loop_file(where: str, path: Path, data: dict, specs: list[MetricSpec]) -> Path | None:
    """A study of loop margins: its loop file, each metric's loop and quantity checked."""
    loops = [m for m in specs if m.metric == "loop_margin"]
    if not loops:
        if "loops" in data:
            raise StudyError(f"{where}: loops is given but no metric is a loop_margin")
        return None
    if len(loops) != len(specs):
        raise StudyError(f"{where}: a study of loop margins takes only loop_margin metrics "
                         f"(it excites its loops instead of running the scenario once)")
    from .loop_analysis import QUANTITIES
    from .loops import PRODUCT_LOOPS, LoopFileError, load_loops

    loop_file = path.parent / str(data["loops"]) if "loops" in data else PRODUCT_LOOPS
    try:
        declared = load_loops(loop_file).loops
    except LoopFileError as error:
        raise StudyError(f"{where}: {error}") from None
    quantities = QUANTITIES + tuple(f"predicted_{q}" for q in QUANTITIES)
    for m in loops:
        if m.options["loop"] not in declared:
            raise StudyError(f"{where}: metric {m.column}: no loop {m.options['loop']!r} in "
                             f"{loop_file} (its loops: {', '.join(declared)})")
        if m.options["quantity"] not in quantities:
            raise StudyError(f"{where}: metric {m.column}: quantity must be one of "
                             f"{', '.join(quantities)}, got {m.options['quantity']!r}")
    return loop_file


def _study_scenario(where: str, path: Path, data: dict, scenarios: Path) -> Scenario:
    if "scenario" not in data:
        raise StudyError(f"{where}: missing scenario")
    base = str(data["scenario"])
    try:
        return load_scenario(path.parent / base if base.endswith(".toml") else base, scenarios)
    except ScenarioError as error:
        raise StudyError(f"{where}: scenario: {error}") from None


def _design(where: str, data: dict) -> tuple[str, int, int]:
    """(design, samples, seed); samples and seed are checked for sampled designs."""
    design = data.get("design", "grid")
    if design not in DESIGNS:
        raise StudyError(f"{where}: design must be one of {', '.join(DESIGNS)}, got {design!r}")
    samples, seed = data.get("samples", 0), data.get("seed", 0)
    if design != "grid":
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise StudyError(f"{where}: a {design} design needs samples >= 1, got {samples!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StudyError(f"{where}: seed must be an integer >= 0, got {seed!r}")
    return design, samples, seed


def _metric_specs(where: str, metrics: Any, factors: set[str]) -> list[MetricSpec]:
    if not isinstance(metrics, dict) or not metrics:
        raise StudyError(f"{where}: needs at least one metric in [metrics]")
    specs = []
    for column, spec in metrics.items():
        if not isinstance(spec, dict) or "metric" not in spec:
            raise StudyError(f"{where}: metric {column}: expected {{ metric = \"name\", ... }}")
        options = {k: v for k, v in spec.items() if k != "metric"}
        try:
            found = check_options(spec["metric"], options)
        except MetricError as error:
            raise StudyError(f"{where}: metric {column}: {error}") from None
        hints = typing.get_type_hints(found.function)
        for key, value in options.items():
            if not _fits(value, hints.get(key, Any)):
                raise StudyError(f"{where}: metric {column}: option {key} takes "
                                 f"{_described(hints[key])}, got {value!r}")
        specs.append(MetricSpec(column, spec["metric"], options))
    clash = sorted((RESERVED_COLUMNS | factors) & set(metrics))
    if clash:
        raise StudyError(f"{where}: metric column name(s) {', '.join(clash)} are taken")
    return specs


def _fits(value: Any, hint: Any) -> bool:
    """Whether a TOML value fits a metric keyword's annotation (float: any number but a
    boolean or NaN; int: an integer; str; tuple[X, ...] and list[X]: a list of X; unions)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, h) for h in typing.get_args(hint))
    if origin in (tuple, list):
        item = typing.get_args(hint)[0] if typing.get_args(hint) else Any
        return isinstance(value, list) and all(_fits(v, item) for v in value)
    if hint is float:
        return (isinstance(value, (int, float)) and not isinstance(value, bool)
                and not math.isnan(value))
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint) if isinstance(hint, type) else True


def _described(hint: Any) -> str:
    """What a metric keyword takes, in words."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (tuple, list) or (args and all(
            typing.get_origin(a) in (tuple, list) for a in args)):
        return "a list of numbers"
    return {float: "a number", int: "an integer", str: "a text"}.get(hint, str(hint))
