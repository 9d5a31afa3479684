"""The Python API (`cosim.run`, `cosim.run_study`, ...), re-exported by `cosim/__init__.py`.

A notebook's whole workflow without the command line: run a scenario (by name, path or
`Scenario`) with parameter overrides, get a `Result` (names, units, columns, metadata,
`to_pandas()`); run a study and get its table as a `SweepResult` (`to_pandas()`).
Bad input raises `UsageError` (or one of its subclasses) before anything runs; a run that
an FMU (or Ctrl-C) stops raises `RunFailed` carrying the partial result, unless
``check=False``, which returns it with its ``status``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Mapping

from .errors import RunFailed, UsageError, require
from .results import Result, ResultFileError, load_result

if TYPE_CHECKING:
    from .loop_analysis import LoopAnalysis
    from .master import RunResult
    from .scenario import Scenario
    from .study import Study
    from .system import SystemSpec

#: where `run_study` writes when no folder is given (as `maglev sweep`)
SWEEPS = Path("results") / "sweeps"


def run(scenario: str | Path | Scenario, *, parameters: Mapping[str, Any] | None = None,
        stop_time: float | None = None, step: float | None = None,
        algorithm: str | None = None, system: str | Path | SystemSpec | None = None,
        record: Iterable[str] | None = None, output_interval: float | None = None,
        input_file: str | Path | None = None, parameters_file: str | Path | None = None,
        check: bool = True) -> Result:
    """Run a scenario and return its recorded time series.

    Parameters
    ----------
    scenario
        A scenario name (see `maglev list`), the path of a scenario .toml file, or a
        `cosim.scenario.Scenario`.
    parameters
        Overrides of parameters and input start values, ``{"plant.body_mass": 40.0}``
        (numbers, Booleans or text), over the system's and the scenario's.
    stop_time, step, algorithm
        Stop time and communication step, s, and ``"gauss-seidel"`` or ``"jacobi"``
        (default: the scenario's).
    system
        A system folder, .ssd or .ssp path, or a loaded `cosim.system.SystemSpec`
        (default: the scenario's, else the product's system).
    record, output_interval
        The variables to record, ``"component.variable"`` (default: the scenario's, else
        every numeric output), every ``output_interval`` s (a multiple of the step;
        default: every communication point).
    input_file, parameters_file
        An input CSV (FMPy's: a time column, s, and a column per ``component.variable``
        input) replacing the scenario's tables for the inputs it names, and an SSP 1.0
        parameter set (.ssv) that ``parameters`` override (README, "Inputs and parameter
        files").
    check
        If True (the default), a run that stops before the stop time raises `RunFailed`
        (its ``result`` holds the rows so far); if False, that result is returned and
        its ``status`` says why it stopped.

    Returns
    -------
    Result
        ``names`` ("time", then "component.variable"), ``units``, ``column(name)``,
        ``to_pandas()``, ``metadata`` and ``status``.

    Raises
    ------
    UsageError
        Before anything runs: unknown scenario, variable or value, a step that does not
        divide the run, FMUs not built, ...
    RunFailed
        An FMU answered discard, error or fatal, or Ctrl-C stopped the run (with
        ``check=True``).
    """
    from .master import simulate

    scenario, spec = scenario_and_system(scenario, system)
    scenario = scenario.with_files(input_file, parameters_file)
    outcome = simulate(spec, scenario, overrides=dict(parameters or {}), step=step,
                       stop_time=stop_time, algorithm=algorithm,
                       record=None if record is None else list(record),
                       output_interval=output_interval)
    return _checked(outcome, scenario.name, check)


def measure_loops(scenario: str | Path | Scenario = "hover", *,
                  loops: Iterable[str] | None = None,
                  parameters: Mapping[str, Any] | None = None,
                  system: str | Path | SystemSpec | None = None,
                  loop_file: str | Path | None = None, linearity: bool = False
                  ) -> LoopAnalysis:
    """Measure loop gains, plant responses and stability margins through the
    co-simulation, as `maglev margins` does (README, "Loop analysis").

    Parameters
    ----------
    scenario
        The operating point: the scenario runs as written, then each loop is excited from
        its stop time on (default "hover": levitating, drives off).
    loops
        Names of the loop file's loops (default: all of them).
    parameters, system
        As for `run`.
    loop_file
        A loop file (default: ``loops.toml`` beside the system file, else the product's).
    linearity
        Measure each loop again at half the amplitude and compare.

    Returns
    -------
    LoopAnalysis
        ``loops`` (each with ``measured``: frequencies (Hz), loop gain L = -C/U, plant
        response, coherences, margins; ``predicted``: the design model's margins where the
        controller is ours), ``table()`` and ``status``.
    """
    from .loop_analysis import analyse

    scenario, spec = scenario_and_system(scenario, system)
    return analyse(scenario, loops=loops, loop_file=loop_file, parameters=parameters,
                   system=spec, linearity=linearity)


def scenario_and_system(scenario: str | Path | Scenario,
                         system: str | Path | SystemSpec | None
                         ) -> tuple[Scenario, SystemSpec]:
    """The scenario and the system `run` was given (loaded), the system's FMUs built."""
    from .scenario import Scenario, load_scenario
    from .system import PRODUCT_SYSTEM, SystemSpec, load_system

    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    spec = (system if isinstance(system, SystemSpec) else
            load_system(system or scenario.system or PRODUCT_SYSTEM))
    check_built(spec)
    return scenario, spec


def _checked(outcome: RunResult, name: str, check: bool) -> Result:
    """The run's `Result`; `RunFailed` carrying it if ``check`` and it stopped early."""
    from .results import as_loaded

    result = as_loaded(outcome)
    if check and not outcome.completed:
        at = outcome.metadata.get("reached_time")
        where = f"at t={at:.9g} s" if at is not None else "before the first point"
        raise RunFailed(f"{name}: the run stopped {where} ({outcome.status}): "
                        f"{outcome.message}", result)
    return result


def check_built(system: SystemSpec) -> None:
    """`UsageError` naming the command that builds the FMUs if a component's FMU is
    missing."""
    for spec in system.components:
        if not spec.source.is_file():
            raise UsageError(f"component {spec.name}: no FMU at {spec.source} (build the "
                             f"FMUs: `make fmus` or `maglev build-fmus`)")


@dataclass
class SweepResult:
    """A sweep's table: ``rows`` (one dict per run: run id, factor values, status,
    message, metrics, wall time), the ``metadata`` of its `study.json` and its folder."""

    folder: Path
    columns: list[str]
    rows: list[dict[str, Any]]
    metadata: dict[str, Any]

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The rows of the runs that did not complete."""
        return [r for r in self.rows if r.get("status") != "completed"]

    def to_pandas(self) -> Any:
        """The table as a `pandas.DataFrame` indexed by ``run_id`` (a metric a failed run
        lacks is NaN there, its ``status`` and ``message`` say why). Needs pandas."""
        pandas = require("pandas", "SweepResult.to_pandas()")
        frame = pandas.DataFrame(self.rows, columns=self.columns)
        return frame.set_index("run_id")

    def series(self, run_id: str) -> Result:
        """The time series of one run (written with ``keep_series=True``)."""
        return load_result(self.folder / "series" / f"{run_id}.csv")


def run_study(study: str | Path | Study, out: str | Path | None = None, *,
          workers: int | None = None, scheduler: str | None = None, serial: bool = False,
          resume: bool = False, keep_series: bool = False,
          system: str | Path | None = None, progress: bool = False,
          max_runs: int | None = None) -> SweepResult:
    """Run a study (as `maglev sweep` does) and return its table.

    ``study`` is a study name (see `maglev list`), a .toml path or a loaded
    `cosim.study.Study`; ``out`` the folder of its table, metadata and figure (default
    ``results/sweeps/STUDY``). ``workers`` local processes (default one per core),
    ``scheduler`` the address of a running Dask scheduler, or ``serial=True`` for this
    process; ``resume=True`` keeps the table in ``out`` and runs only the runs it lacks;
    ``keep_series=True`` also writes each run's time series (`SweepResult.series`);
    ``max_runs`` refuses a larger design before it is drawn. Needs dask (the ``sweep``
    extra). Runs that fail are rows with their status, not exceptions; bad input raises
    `UsageError` before anything runs.
    """
    require("distributed", "cosim.run_study()", "sweep", package="dask")
    from .study import Study
    from .sweep import sweep as run_sweep

    if not isinstance(study, Study):
        study = load_study(study, max_runs=max_runs)
    folder = Path(out) if out is not None else SWEEPS / study.name
    run_sweep(study, folder, workers=workers, scheduler=scheduler, serial=serial,
              resume=resume, keep_series=keep_series, system_path=system, progress=progress)
    return load_sweep(folder)


def load_study(name_or_path: str | Path, *, max_runs: int | None = None) -> Study:
    """A study by name (see `maglev list`) or .toml path; a design of more than
    ``max_runs`` runs (default one million) is refused before anything is drawn."""
    from .study import MAX_RUNS
    from .study import load_study as load

    if max_runs is not None and max_runs < 1:
        raise UsageError(f"max_runs must be >= 1, got {max_runs}")
    return load(name_or_path, max_runs=MAX_RUNS if max_runs is None else max_runs)


def load_sweep(folder: str | Path) -> SweepResult:
    """The table (`runs.csv`) and metadata (`study.json`) of a sweep's folder."""
    from .sweep import METADATA, TABLE, read_table

    folder = Path(folder)
    if not (folder / TABLE).is_file():
        raise ResultFileError(f"no sweep table at {folder / TABLE}")
    columns, rows = read_table(folder / TABLE)
    meta_path = folder / METADATA
    try:
        metadata = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (OSError, ValueError) as error:
        raise ResultFileError(f"{meta_path} is not a sweep's metadata: {error}") from None
    return SweepResult(folder, columns, rows, metadata)
