"""`maglev sweep`: the runs of a study (`cosim.study`) on dask.distributed, one result table.

Where the runs go:

- default: an embedded `LocalCluster` with one single-threaded worker process per core
  (``workers`` to choose how many);
- ``scheduler="tcp://HOST:PORT"``: an existing cluster (`dask scheduler`, `dask worker
  --nthreads 1 ...`). Its workers need this project installed (the same version); the
  system (the .ssd and its FMUs) travels with the sweep as a worker plugin, so the workers
  need no shared folder;
- ``serial=True``: one run after the other in this process (no Dask).

Each worker unpacks the system once and keeps its FMU instances between runs
(`KeptInstances`: fmi2Terminate, fmi2Reset, new parameters), which gives the same results
bitwise as new instances. The runs of one worker process run one at a time (the
instances are named after their components, and Python FMUs share the interpreter).

What is written into ``out``:

- ``runs.csv``: a row per run (run id, index, factor values, status, message, metrics,
  wall time), appended as each run finishes, so an interrupted sweep keeps every
  finished row. Numbers are written with 17 significant digits (they read back bitwise).
  ``resume=True`` skips the runs that have a row (a "lost" run is tried again), and the
  table is rewritten in run order at the end with the last row of each run. A table
  found is checked first (`Table`, `check_table`): damaged rows (and a damaged header) go
  to ``runs.set-aside.txt`` and are run again, rows of another design are refused. Each
  row is one write, cut back if it fails (a full disk): the table never holds part of a
  row.
- ``study.json``: the study, its file's text, the seed, the system's digest and its FMUs'
  GUIDs, the versions of Python and the packages, and the counts.
- ``summary.png``: each metric over the factor (1 factor), a heat map (2 factors) or a
  histogram with percentiles (random samples, or more factors).
- ``series/RUN_ID.csv`` and ``.json``: the time series, only with ``keep_series``.

A run that fails (an FMU discards or errs, a value is refused, a metric has no data or
gives NaN) is a row with its status and message; a run whose worker dies is moved to
another worker by the scheduler (up to its `allowed-failures`, then it is a "lost" row).
One run never stops the sweep; what every run would refuse (an unknown variable, a value
of the wrong type or outside its declared range or choices, a step that does not divide
the run or the controller's sample time) is refused before any (`check_study`). A file
that cannot be written stops it with `SweepWriteError`, saying what the table keeps.
"""
from __future__ import annotations

import csv
import dataclasses
import errno
import fcntl
import hashlib
import importlib.util
import io
import json
import logging
import math
import os
import platform
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time as clock
import zipfile
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

from .checks import SAMPLED, ValueCheckError, check_sample_time, choice_value, choices
from .errors import CosimError, UsageError
from .fmu import KeptInstances
from .master import ConfigurationError, RunResult, simulate
from .metrics import METRICS, MetricError
from .study import Run, Study, StudyError, scenario_digest
from .system import PRODUCT_SYSTEM, SystemFileError, SystemSpec, load_system
from .wiring import given_values, step_count

TABLE, METADATA, FIGURE = "runs.csv", "study.json", "summary.png"
#: the file in ``out`` a sweep holds locked (flock) from its first write to its last
LOCK = ".sweep.lock"
#: where rows that `--resume` could not trust go, as they were, with why
SET_ASIDE = "runs.set-aside.txt"
TEXT = ("run_id", "status", "message")  # the table's columns that are never numbers
#: the statuses a row can have: a run's ("completed", "failed", "lost") or the FMI status
#: that stopped it
STATUSES = ("completed", "failed", "lost", "discard", "error", "fatal", "pending",
            "interrupted")
#: statuses of rows that --resume runs again
RETRIED = ("lost", "interrupted")


class SweepWriteError(CosimError):
    """A file of the sweep could not be written (a full disk, a folder gone read-only); the
    message says what was kept."""


class SweepBusyError(UsageError):
    """Another sweep is writing into the same folder (it holds `LOCK`); nothing written."""


# ----- the system as bytes, for workers anywhere -----
@dataclass(frozen=True)
class SystemBundle:
    """The system as an .ssp archive in memory, with a digest of its contents."""

    digest: str
    archive: bytes
    guids: dict[str, str]
    outputs: frozenset[str]  # "component.variable" of the numeric outputs
    #: per component, what the checks before the first run need of each variable
    variables: dict[str, dict[str, "Variable"]] = field(default_factory=dict)
    #: sampled components (`cosim.checks.SAMPLED`): name -> (sample-time parameter, its
    #: value from the system file, else its start value)
    sampled: dict[str, tuple[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class Variable:
    """A model variable as its modelDescription declares it."""

    type: str
    causality: str
    unit: str = ""
    minimum: float | None = None
    maximum: float | None = None
    choices: dict[str, int] = field(default_factory=dict)  # `cosim.checks.choices`

    @classmethod
    def of(cls, v: Any) -> "Variable":
        """From fmpy's ModelVariable."""
        def bound(text: Any) -> float | None:
            try:
                return None if text is None else float(text)
            except ValueError:
                return None
        return cls(v.type, v.causality, v.unit or "", bound(v.min), bound(v.max), choices(v))


def bundle(system: SystemSpec) -> SystemBundle:
    """Zip the system's .ssd and FMUs (at their paths relative to the .ssd)."""
    from fmpy import read_model_description

    path = Path(system.path)
    root = (Path(system._scratch.name) if path.suffix == ".ssp"  # unpacked by load_system
            else path if path.is_dir() else path.parent)
    ssd = (path if path.suffix == ".ssd" else root / "SystemStructure.ssd").read_bytes()
    digest = hashlib.sha256(ssd)
    buffer = io.BytesIO()
    guids, outputs, variables = {}, set(), {}
    sampled: dict[str, tuple[str, Any]] = {}
    with zipfile.ZipFile(buffer, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        for spec in system.components:
            try:
                relative = spec.source.relative_to(root.resolve())
                data = spec.source.read_bytes()
            except ValueError:
                raise SystemFileError(f"component {spec.name}: its FMU {spec.source} lies "
                                      f"outside the system folder {root}") from None
            except OSError as error:
                raise SystemFileError(f"component {spec.name}: cannot read its FMU "
                                      f"{spec.source} ({error.strerror}; `make fmus` builds "
                                      f"the product's)") from None
            digest.update(data)
            z.writestr(str(relative), data)
            description = read_model_description(str(spec.source), validate=False)
            guids[spec.name] = description.guid
            outputs |= {f"{spec.name}.{v.name}" for v in description.modelVariables
                        if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")}
            variables[spec.name] = {v.name: Variable.of(v) for v in description.modelVariables}
            parameter = SAMPLED.get(description.modelName or "", "")
            starts = {v.name: v.start for v in description.modelVariables}
            if parameter in starts:
                sampled[spec.name] = (parameter, spec.parameters.get(parameter,
                                                                     starts[parameter]))
    return SystemBundle(digest.hexdigest(), buffer.getvalue(), guids, frozenset(outputs),
                        variables, sampled)


def check_recorded(system: SystemBundle, study: Study) -> None:
    """Every output a metric reads is a numeric output of the system (else StudyError
    before any run)."""
    for m in study.metrics:
        for name in METRICS[m.metric].variables(m.options):
            if name not in system.outputs:
                raise StudyError(f"metric {m.column} reads {name}, which is not a numeric "
                                 f"output of the system")


def check_study(system: SystemBundle, study: Study, runs: list[Run]) -> None:
    """What every run would refuse, refused once before any run (StudyError naming the
    study file and the setting): the outputs the metrics read; each fixed parameter and
    factor names a parameter or input of the system and takes the given values (their
    type and the declared range or choices; a distribution's drawn values); the step
    divides the run and each run's sample times are whole multiples of it."""
    where = study.path.name
    check_recorded(system, study)
    scenario = study.scenario
    start, stop = scenario.start_time, study.stop_time or scenario.stop_time
    try:
        step = (stop - start) / step_count(start, stop, study.step or scenario.step)
    except ConfigurationError as error:
        raise StudyError(f"{where}: {error}") from None
    for name, value in study.parameters.items():
        _check_values(system, f"{where}: parameter {name}", name, [value])
    for f in study.factors:
        label = f"{where}: factor {f.variable}"
        if f.distribution:
            variable = _settable(system, label, f.variable)
            if variable.type != "Real":
                raise StudyError(f"{label}: a {f.distribution} distribution draws Real values, "
                                 f"and {f.variable} is {_an(variable.type)}: give a list")
        if f.distribution:  # Real numbers by construction: only their range
            _check_values(system, label, f.variable, [r.factors[f.variable] for r in runs],
                          typed=False)
        else:
            _check_values(system, label, f.variable, list(f.values))
    _check_sample_times(system, study, runs, step)


def _check_sample_times(system: SystemBundle, study: Study, runs: list[Run],
                        step: float) -> None:
    """The sample time each run gives each sampled component (its factor or fixed
    parameter, else the scenario's, else the system's) is a whole multiple of ``step``."""
    given = {g.name: g.value for g in given_values(None, study.scenario)}
    for component, (parameter, value) in system.sampled.items():
        name = f"{component}.{parameter}"
        base = given.get(name, value)
        for sample in _distinct([study.overrides(run).get(name, base) for run in runs]):
            try:
                check_sample_time(name, float(sample), step)
            except ValueCheckError as error:
                raise StudyError(f"{study.path.name}: {error}") from None
            except (TypeError, ValueError):  # not a number: the run's own check names it
                continue


def _settable(system: SystemBundle, where: str, name: str) -> Variable:
    component, _, short = name.partition(".")
    if component not in system.variables:
        raise StudyError(f"{where}: the system has no component {component!r} (components: "
                         f"{', '.join(system.variables)})")
    variable = system.variables[component].get(short)
    if variable is None:
        raise StudyError(f"{where}: {component} has no variable {short!r}")
    if variable.causality not in ("parameter", "input"):
        raise StudyError(f"{where}: {name} is {_an(variable.causality)}; only parameters and "
                         f"inputs take values")
    return variable


#: what a TOML value must be for a variable of each type (a float for an Integer only
#: where it is whole: a grid's range gives floats)
ACCEPTS: dict[str, Callable[[Any], bool]] = {
    "Real": lambda v: (isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v)),
    "Integer": lambda v: (not isinstance(v, bool) and (isinstance(v, int) or (
        isinstance(v, float) and v.is_integer())) and -2**31 <= v < 2**31),
    "Enumeration": lambda v: not isinstance(v, bool) and isinstance(v, int),
    "Boolean": lambda v: isinstance(v, bool),
    "String": lambda v: isinstance(v, str),
}


def _check_values(system: SystemBundle, where: str, name: str, values: list[Any],
                  typed: bool = True) -> None:
    variable = _settable(system, where, name)
    if variable.choices:  # by number or by name, as `cosim.checks` takes them
        for value in _distinct(values):
            try:
                choice_value(variable.choices, value, where)
            except ValueCheckError as error:
                raise StudyError(str(error)) from None
        return
    accepts = ACCEPTS.get(variable.type, lambda v: True)
    for value in _distinct(values) if typed else ():
        if not accepts(value):
            hint = " (a number, without quotes)" if isinstance(value, str) else ""
            shown = ("true" if value else "false") if isinstance(value, bool) else repr(value)
            raise StudyError(f"{where}: {shown} is not {_an(variable.type)} value{hint}")
    numbers = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if not numbers:
        return
    unit = f" {variable.unit}" if variable.unit else ""
    low, high = min(numbers), max(numbers)
    if variable.minimum is not None and low < variable.minimum:
        raise StudyError(f"{where}: {low!r} is below its minimum {variable.minimum:g}{unit}")
    if variable.maximum is not None and high > variable.maximum:
        raise StudyError(f"{where}: {high!r} is above its maximum {variable.maximum:g}{unit}")


def _an(word: str) -> str:
    return f"{'an' if word[0] in 'AEIOUaeiou' else 'a'} {word}"


def _distinct(values: list[Any]) -> list[Any]:
    """The values once each (by type and value: 1, 1.0 and true differ)."""
    return list({(type(v), repr(v)): v for v in values}.values())


class SystemOnWorker(WorkerPlugin):
    """A worker plugin: the system unpacked once per worker process, its kept instances,
    and a lock so that the runs of one process take turns."""

    def __init__(self, system: SystemBundle) -> None:
        self.bundle = system
        self.name = f"maglev-system-{system.digest[:16]}"

    def setup(self, worker: Any = None) -> None:
        if threading.current_thread() is threading.main_thread():
            # Ctrl-C at a terminal reaches the whole process group: the client stops the
            # sweep and the cluster, the workers need not (and would print tracebacks)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        self.folder = tempfile.mkdtemp(prefix="maglev-sweep-")
        archive = Path(self.folder) / "system.ssp"
        archive.write_bytes(self.bundle.archive)
        self.system = load_system(archive)
        self.instances = KeptInstances()
        self.lock = threading.Lock()

    def teardown(self, worker: Any = None) -> None:
        self.instances.close()
        shutil.rmtree(self.folder, ignore_errors=True)


# ----- one run -----
@dataclass
class Outcome:
    """What one run gives back: status, message, metrics, wall time (and its series)."""

    status: str
    message: str
    metrics: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    series: RunResult | None = None


def execute(system: SystemSpec, study: Study, run: Run,
            instances: KeptInstances | None = None, keep_series: bool = False) -> Outcome:
    """One run of the study through the master, and its metrics; never raises for a bad
    run (a refused setup is "failed"). The run records what the metrics read (every
    output with ``keep_series``)."""
    started = clock.perf_counter()
    try:
        result: Any = (_loop_analysis(system, study, run) if study.loop_file is not None else
                       simulate(system, study.scenario, overrides=study.overrides(run),
                                stop_time=study.stop_time, step=study.step, plot=[],
                                record=None if keep_series else study.recorded(),
                                instances=instances))
    except ConfigurationError as error:
        return Outcome("failed", str(error), wall_seconds=clock.perf_counter() - started)
    outcome = Outcome(result.status if not result.completed else "completed", result.message,
                      series=result if keep_series and study.loop_file is None else None)
    if result.completed:
        try:
            outcome.metrics = {m.column: METRICS[m.metric](result, **m.options)
                               for m in study.metrics}
            nan = [column for column, value in outcome.metrics.items() if math.isnan(value)]
            if nan:
                raise MetricError(f"{', '.join(nan)}: not a number (NaN)")
        except MetricError as error:
            outcome.status, outcome.message = "failed", f"metric: {error}"
            outcome.metrics = {}
    outcome.wall_seconds = clock.perf_counter() - started
    return outcome


def _loop_analysis(system: SystemSpec, study: Study, run: Run) -> Any:
    """A study of loop margins: the run's loops excited (`cosim.loop_analysis.analyse`)."""
    from .loop_analysis import analyse

    scenario = study.scenario
    for key in ("stop_time", "step"):
        if getattr(study, key) is not None:
            scenario = dataclasses.replace(scenario, **{key: getattr(study, key)})
    return analyse(scenario, loops=study.excited_loops(), loop_file=study.loop_file,
                   parameters=study.overrides(run), system=system)


def _execute_on_worker(plugin: str, study: Study, run: Run, keep_series: bool) -> Outcome:
    from distributed import get_worker

    on_worker: Any = get_worker().plugins[plugin]  # a SystemOnWorker
    with on_worker.lock:
        return execute(on_worker.system, study, run, on_worker.instances, keep_series)


# ----- the result table -----
def columns_of(study: Study) -> list[str]:
    return (["run_id", "index"] + [f.variable for f in study.factors] + ["status", "message"]
            + [m.column for m in study.metrics] + ["wall_seconds"])


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def _parsed(text: str) -> Any:
    """A table cell back as a number where it is one."""
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_table(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """The columns and rows of a result table as they are (cells as numbers where they
    are; a metric a failed run lacks is None), unchecked: `Table` checks a table it
    resumes."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        rows = [{name: cell if name in TEXT else None if cell == "" else _parsed(cell)
                 for name, cell in zip(header, line)} for line in reader if line]
    return header, rows


def _encoded(cells: list[str]) -> bytes:
    """One table row as the csv module writes it (quoted where needed, CRLF)."""
    buffer = io.StringIO()
    csv.writer(buffer).writerow(cells)
    return buffer.getvalue().encode("utf-8", "surrogateescape")


def _lines(data: bytes) -> list[str]:
    """The file's physical lines (each with its "\\n"), bytes that are not UTF-8 kept as
    surrogates so that they can be written back as they were."""
    parts = data.decode("utf-8", "surrogateescape").split("\n")
    return [p + "\n" for p in parts[:-1]] + ([parts[-1]] if parts[-1] else [])


class _Lines:
    """The lines from ``start`` on, as the csv module reads them, telling which it read last."""

    def __init__(self, lines: list[str], start: int) -> None:
        self.lines, self.last = lines, start - 1

    def __iter__(self) -> Iterator[str]:
        for k in range(self.last + 1, len(self.lines)):
            self.last = k
            yield self.lines[k]


def _records(lines: list[str]) -> Iterator[tuple[int, str, list[str] | None]]:
    """(first line, text, cells) of each CSV record, cells None where the csv module cannot
    read it. A damaged record that took more than one line (a stray quote swallows what
    follows) gives only its first line, and reading starts again on the next one."""
    start = 0
    while start < len(lines):
        source = _Lines(lines, start)
        reader = csv.reader(source, strict=True)
        while True:
            try:
                cells = next(reader)
            except StopIteration:
                return
            except csv.Error:
                yield start, lines[start], None
                start += 1
                break
            end = source.last + 1
            yield start, "".join(lines[start:end]), cells
            start = end


@dataclass
class TableContents:
    """What a result table holds, checked against the study's design."""

    header: list[str] | None = None
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)  # good ones, last wins
    records: int = 0  # data records, good or not
    set_aside: list[tuple[int, str, str]] = field(default_factory=list)  # line, why, text
    foreign: list[str] = field(default_factory=list)  # run ids of another design
    clean_end: bool = True  # the file ends with a whole line

    def reasons(self) -> dict[str, int]:
        """How many records were set aside, by kind of damage."""
        counts: dict[str, int] = {}
        for _, why, _ in self.set_aside:
            kind = why.split(":")[0]
            counts[kind] = counts.get(kind, 0) + 1
        return counts


RUN_ID = re.compile(r"[0-9a-f]{16}")
#: a run id that differs from the design's id of its row's index in at most this many hex
#: digits is a damaged one (a typo, a flipped byte); another study's ids share 1 of 16
#: digits on average, and 3 or more by chance in 1 of about 6e15 rows
DAMAGED_DIGITS = 2


def check_table(data: bytes, columns: list[str], design: dict[str, Run]) -> TableContents:
    """Read a table's bytes: every row must have every column and its line's end, a known
    status, numbers that parse (no NaN), the design's index and factor values for its run
    id, and every metric if it completed; other rows are set aside (with why), and so is a
    damaged header (the rows are then read with ``columns``). A well-formed row whose run
    id is not in ``design`` is foreign, unless the id is the one of the design's run at its
    index but for a damaged digit or two (then it is set aside)."""
    found = TableContents(clean_end=not data or data.endswith(b"\n"))
    by_index: dict[int, Run] = {}
    for line, text, cells in _records(_lines(data)):
        if found.header is None:
            found.header = _header(line, text, cells, columns, found)
            continue
        if cells == []:  # a blank line
            continue
        found.records += 1
        why = _damage(text, cells, columns)
        if why is None and cells is not None and cells[0] not in design:
            by_index = by_index or {r.index: r for r in design.values()}
            why = _damaged_id(cells, by_index)
            if why is None:
                found.foreign.append(cells[0])
                continue
        if why is None and cells is not None:
            row, why = _checked_row(dict(zip(columns, cells)), columns, design[cells[0]])
            if row is not None:
                found.rows[row["run_id"]] = row
                continue
        found.set_aside.append((line + 1, str(why), text))
    return found


def _header(line: int, text: str, cells: list[str] | None, columns: list[str],
            found: TableContents) -> list[str]:
    """The table's header as found; a damaged one (NUL bytes, not UTF-8, not CSV: a
    power loss's work, not another study's) is set aside, and the rows are read with
    ``columns``."""
    why = _garbled(text, cells)
    if why is None and cells is not None:
        return cells
    found.set_aside.append((line + 1, f"damaged header: {why}", text))
    return list(columns)


def _garbled(text: str, cells: list[str] | None) -> str | None:
    """Why a record is no text the table's writer could have written, if it is not."""
    if "\x00" in text:
        return "NUL bytes"
    if any("\udc80" <= c <= "\udcff" for c in text):
        return "not UTF-8 text"
    if cells is None:
        return "not CSV: unbalanced quotes"
    return None


def _damage(text: str, cells: list[str] | None, columns: list[str]) -> str | None:
    """Why a record cannot be a row of this table, before its cells are looked at (a
    last line without its line break is torn, whatever it holds: each row is written
    whole, its CRLF included)."""
    why = _garbled(text, cells)
    if why is not None or cells is None:
        return why
    if len(cells) != len(columns):
        return f"torn: {len(cells)} of {len(columns)} cells"
    if not text.endswith("\n"):
        return "torn: the last line has no line break"
    if not RUN_ID.fullmatch(cells[0]):
        return f"bad run id: {cells[0][:20]!r}"
    return None


def _damaged_id(cells: list[str], by_index: dict[int, Run]) -> str | None:
    """Why a run id not in the design is a damaged one, or None if it is another
    study's (see `DAMAGED_DIGITS`)."""
    run = by_index.get(int(cells[1])) if cells[1].isdigit() else None
    if run is None or sum(a != b for a, b in zip(cells[0], run.run_id)) > DAMAGED_DIGITS:
        return None
    return f"bad run id: {cells[0]} for run {run.index}, whose id is {run.run_id}"


def _checked_row(cells: dict[str, str], columns: list[str], run: Run
                 ) -> tuple[dict[str, Any] | None, str | None]:
    """The row as values, or None and why it is set aside."""
    if cells["status"] not in STATUSES:
        return None, f"unknown status: {cells['status'][:20]!r}"
    if cells["index"] != str(run.index) or any(cells[k] != _cell(v)
                                               for k, v in run.factors.items()):
        return None, "not the design's values: index or factor values differ from the run id's"
    row: dict[str, Any] = {"run_id": run.run_id, "index": run.index, **run.factors,
                           "status": cells["status"], "message": cells["message"]}
    numbers = columns[len(row):]  # the metrics, then wall_seconds
    for name in numbers:
        text = cells[name]
        if text == "" and name != "wall_seconds" and cells["status"] != "completed":
            row[name] = None
            continue
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if math.isnan(value) or (name == "wall_seconds" and not 0 <= value < math.inf):
            what = "empty" if text == "" else repr(text[:20])
            return None, f"not a number: {name} is {what}"
        row[name] = value
    return row, None


class Table:
    """runs.csv, appended row by row, rewritten in run order at the end.

    A table found in the folder is checked (`check_table`): rows of another design are
    refused (StudyError, the folder left as it was); damaged rows are set aside into
    `SET_ASIDE` (their text as it was, with why) and the table is rewritten without them,
    which also cuts a torn last line. Each row is one write of the whole line; a write that
    fails is cut back to the row before, so the table never keeps part of a row."""

    def __init__(self, path: Path, columns: list[str], resume: bool,
                 design: dict[str, Run]) -> None:
        self.path, self.columns = path, columns
        found = TableContents()
        if path.exists():
            found = check_table(path.read_bytes(), columns, design)
        fresh = found.header is None or (not found.records and found.header != columns and
                                         ",".join(columns).startswith(",".join(found.header)))
        if not fresh:
            self._refuse(found, resume)
        self.rows = found.rows
        self.found = found
        if fresh or found.set_aside or not found.clean_end:
            self._set_aside(found.set_aside)
            self.rewrite(list(self.rows))  # in the order found
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND)

    def _refuse(self, found: TableContents, resume: bool) -> None:
        if found.header != self.columns:
            raise StudyError(f"{self.path} has other columns than this study ("
                             f"{', '.join(map(str, found.header or []))[:200]}); choose "
                             f"another out folder")
        if found.records and not resume:
            raise StudyError(f"{self.path} holds a sweep's table already; resume=True finishes "
                             f"it, or choose another out folder")
        if found.foreign:
            raise StudyError(f"{self.path} holds {len(found.foreign)} run(s) of another study "
                             f"(run id {found.foreign[0]} is not in this design: the study, "
                             f"its scenario or the system changed); the table is left as it "
                             f"was: choose another out folder")

    def _set_aside(self, records: list[tuple[int, str, str]]) -> None:
        """Append the records to `SET_ASIDE` and flush it to the disk before the table is
        rewritten without them. A record whose text is there already (set aside by a
        --resume whose rewrite then failed) is not written again."""
        if not records:
            return
        path = self.path.with_name(SET_ASIDE)
        kept = b"\n" + path.read_bytes() if path.exists() else b""
        stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
        with open(path, "ab") as f:
            for line, why, text in records:
                data = text.encode("utf-8", "surrogateescape").rstrip(b"\r\n") + b"\n"
                if b"\n" + data not in kept:
                    f.write(f"# {stamp} {self.path.name} line {line}: {why}\n".encode() + data)
            f.flush()
            os.fsync(f.fileno())
        _sync_folder(path.parent)

    def finished(self) -> set[str]:
        return {i for i, row in self.rows.items() if row["status"] not in RETRIED}

    def _line(self, row: dict[str, Any]) -> bytes:
        return _encoded([_cell(row[c]) if row.get(c) is not None else ""
                         for c in self.columns])

    def append(self, row: dict[str, Any]) -> None:
        """Append one row (OSError if it cannot be written whole; then none of it is: the
        file is cut back to its size before the row)."""
        data, written = memoryview(self._line(row)), 0
        size = os.fstat(self.fd).st_size
        try:
            while written < len(data):
                written += os.write(self.fd, data[written:])
        except OSError:
            with suppress(OSError):
                os.ftruncate(self.fd, size)
            raise
        self.rows[row["run_id"]] = row

    def rewrite(self, order: list[str]) -> None:
        """Write the table anew (header, one row per run, in ``order``) with
        `_replace_whole`: the table is whole at every moment, on the disk too."""
        position = {run_id: k for k, run_id in enumerate(order)}

        def write(f: BinaryIO) -> None:
            f.write(_encoded(self.columns))
            for run_id in sorted(self.rows, key=lambda i: position.get(i, -1)):
                f.write(self._line(self.rows[run_id]))
        _replace_whole(self.path, write)

    def close(self, order: list[str]) -> None:
        """Rewrite the table with one row per run in run order."""
        os.close(self.fd)
        self.rewrite(order)


def _row(run: Run, outcome: Outcome) -> dict[str, Any]:
    return {"run_id": run.run_id, "index": run.index, **run.factors, "status": outcome.status,
            "message": outcome.message, **outcome.metrics, "wall_seconds": outcome.wall_seconds}


# ----- the sweep -----
@dataclass
class SweepSummary:
    """How a sweep went."""

    total: int
    skipped: int = 0
    ran: int = 0
    interrupted: bool = False
    rows: list[dict[str, Any]] = field(default_factory=list)
    #: rows of the table found that were set aside (to be run again), by kind of damage
    set_aside: dict[str, int] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] != "completed"]


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for package in ("maglev-cosim", "numpy", "scipy", "fmpy", "numba", "dask", "distributed"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            pass
    return out


def _metadata(study: Study, system: SystemBundle, system_path: Path, where: str,
              summary: SweepSummary, state: str) -> dict[str, Any]:
    counts: dict[str, int] = {}
    for row in summary.rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    return {
        "study": study.name, "study_file": str(study.path), "study_text": study.path.read_text(),
        "description": study.description, "design": study.design, "seed": study.seed,
        "samples": study.samples, "scenario": study.scenario.name,
        "scenario_digest": scenario_digest(study.scenario, study.stop_time, study.step),
        "stop_time": study.stop_time or study.scenario.stop_time,
        "step": study.step or study.scenario.step,
        "factors": [f.variable for f in study.factors],
        "metrics": {m.column: {"metric": m.metric, **m.options,
                               "unit": METRICS[m.metric].unit_with(m.options)} for m in study.metrics},
        "system": str(system_path), "system_digest": system.digest, "fmus": system.guids,
        "versions": versions(), "where": where, "state": state,
        "runs": summary.total, "skipped_as_finished": summary.skipped, "ran": summary.ran,
        "counts": counts, "written": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def sweep(study: Study, out: Path, *, workers: int | None = None, scheduler: str | None = None,
          serial: bool = False, resume: bool = False, keep_series: bool = False,
          system_path: str | Path | None = None, progress: bool = False,
          on_row: Callable[[dict[str, Any]], None] | None = None) -> SweepSummary:
    """Run the study's runs (see the module docstring) and write the table, metadata and
    figure into ``out``. Ctrl-C stops it with every finished row kept (``interrupted``).

    The study is checked against the system (`check_study`, StudyError) and the cluster
    reached, its workers given the system (`_connected`), before ``out`` is touched. Then
    ``out`` is locked for the whole sweep (`LOCK`; another sweep writing into it is
    `SweepBusyError`) and a table already there is checked (`Table`: rows of another
    design are refused, damaged ones set aside). A file that cannot be written (a full
    disk) stops the sweep with `SweepWriteError`, saying what the table keeps; every
    finished row in it is whole, and ``resume`` runs the rest. Any other error stops it
    with the state "failed: ..." in the metadata, and goes on up."""
    path = Path(system_path or study.scenario.system or PRODUCT_SYSTEM)
    system = load_system(path)
    packed = bundle(system)
    runs = study.runs(packed.digest)
    check_study(packed, study, runs)
    where = "serial" if serial else scheduler or f"LocalCluster({workers or os.cpu_count()})"
    with _connected(packed, serial, workers, scheduler) as client, _locked(out):
        return _sweep_locked(study, out, runs, resume, lambda pending, finish, bar: (
            _serial(study, system, pending, keep_series, finish, bar) if client is None else
            _distributed(client, study, packed, pending, keep_series, finish, bar)),
            lambda summary, state: _metadata(study, packed, path, where, summary, state),
            progress, on_row, factor_units(packed, study))


def factor_units(system: SystemBundle, study: Study) -> dict[str, str]:
    """The unit of each factor's variable, as its model description declares it."""
    units = {}
    for factor in study.factors:
        component, _, name = factor.variable.partition(".")
        variable = system.variables.get(component, {}).get(name)
        units[factor.variable] = variable.unit if variable is not None else ""
    return units


#: a sweep's loop: runs the pending runs, giving each outcome to ``finish``
Loop = Callable[[list[Run], Callable[[Run, "Outcome"], None], Any], None]


def _sweep_locked(study: Study, out: Path, runs: list[Run], resume: bool, loop: Loop,
                  describe: Callable[["SweepSummary", str], dict[str, Any]], progress: bool,
                  on_row: Callable[[dict[str, Any]], None] | None,
                  units: dict[str, str] | None = None) -> SweepSummary:
    """The sweep once ``out`` is locked: the table checked, the runs it lacks run, the
    table, metadata (``describe``) and figure (its factor axes in ``units``) written."""
    order = [r.run_id for r in runs]
    table = _open_table(out, study, resume, runs)
    done = table.finished()
    pending = [r for r in runs if r.run_id not in done]
    summary = SweepSummary(len(runs), skipped=len(runs) - len(pending),
                           set_aside=table.found.reasons())

    def write_metadata(state: str) -> None:
        summary.rows = [table.rows[i] for i in order if i in table.rows]
        _write_whole(out / METADATA, json.dumps(describe(summary, state), indent=2))

    def finish(run: Run, outcome: Outcome) -> None:
        row = _row(run, outcome)
        try:
            if outcome.series is not None:
                from .results import write_result
                write_result(outcome.series, out / "series", run.run_id)
            table.append(row)
        except OSError as error:
            error.filename = error.filename or str(table.path)
            raise _Unwritable(error) from None
        summary.ran += 1
        if on_row is not None:
            on_row(row)

    try:
        write_metadata("running")
    except OSError as error:
        with suppress(OSError):
            table.close(order)
        raise SweepWriteError(f"cannot write {_what(error, out)}: nothing was run") from None
    bar = _bar(len(pending), progress)
    failure = _run_then_close(lambda: loop(pending, finish, bar), summary, bar,
                              lambda: table.close(order), write_metadata)
    _conclude(study, out, summary, failure, len(runs), sum(1 for i in order
                                                          if i in table.finished()), units)
    return summary


def _conclude(study: Study, out: Path, summary: SweepSummary, failure: OSError | None,
              total: int, kept: int, units: dict[str, str] | None = None) -> None:
    """After the loop: the write that failed as one `SweepWriteError` saying what the table
    keeps, else the figure (if the sweep was not interrupted)."""
    if failure is not None:
        rest = ("resume=True runs the rest once it can write" if kept < total else
                "in the order they finished; resume=True puts them in run order once it can "
                "write")
        raise SweepWriteError(f"cannot write {_what(failure, out)}: the sweep stopped; "
                              f"{TABLE} keeps {kept} of {total} runs, each row whole, {rest}")
    if summary.rows and not summary.interrupted:
        if importlib.util.find_spec("matplotlib") is None:
            logging.getLogger("cosim").warning("no %s: matplotlib is not installed (pip "
                                               "install 'maglev-cosim[plot]')", FIGURE)
            return
        from .plot import plot_study
        try:
            plot_study(study, summary.rows, out / FIGURE, units)
        except OSError as error:
            raise SweepWriteError(f"cannot write {_what(error, out / FIGURE)}; {TABLE} and "
                                  f"{METADATA} are complete") from None


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """``out`` (made if need be) locked for this sweep: an exclusive flock on its `LOCK`
    file, held until the sweep ends (the process's end lets it go too). Another sweep
    holding it is `SweepBusyError`, before anything is read or written: two sweeps on one
    table would interleave and truncate each other's rows."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError as error:
        raise SweepWriteError(f"cannot write {_what(error, out)}: nothing was run") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepBusyError(f"another sweep is writing into {out}") from None
        except OSError as error:
            raise SweepWriteError(f"cannot lock {_what(error, out / LOCK)}: nothing was "
                                  f"run") from None
        yield
    finally:
        os.close(fd)


def _open_table(out: Path, study: Study, resume: bool, runs: list[Run]) -> "Table":
    try:
        return Table(out / TABLE, columns_of(study), resume, {r.run_id: r for r in runs})
    except OSError as error:
        raise SweepWriteError(f"cannot write {_what(error, out)}: nothing was run") from None


def _run_then_close(run: Callable[[], None], summary: SweepSummary, bar: Any,
                    close_table: Callable[[], None], write_metadata: Callable[[str], None]
                    ) -> OSError | None:
    """Run the sweep's loop, then close the table and write the metadata, whatever
    happened: Ctrl-C marks the summary interrupted; the first write that failed is
    returned; any other error is the state "failed: TYPE: MESSAGE" and goes on up."""
    failure: OSError | None = None
    broke = ""  # what else stopped the loop (the error goes on up)
    try:
        with quieted_logs():
            run()
    except KeyboardInterrupt:
        summary.interrupted = True
    except _Unwritable as stop:
        failure = stop.error
    except Exception as error:
        broke = f"failed: {type(error).__name__}: {(str(error).splitlines() or [''])[0]}"
        raise
    finally:
        if bar is not None:
            bar.close()
        try:
            close_table()
        except OSError as error:
            failure = failure or error
        state = ("stopped: cannot write" if failure else broke or
                 ("interrupted" if summary.interrupted else "finished"))
        try:
            write_metadata(state)
        except OSError as error:
            failure = failure or error
    return failure


class _Unwritable(CosimError):
    """A row could not be written: stops the sweep's loop (then `SweepWriteError`)."""

    def __init__(self, error: OSError) -> None:
        super().__init__(str(error))
        self.error = error


def _what(error: OSError, fallback: Path) -> str:
    """'PATH (reason)' of a failed write."""
    return f"{error.filename or fallback} ({error.strerror or error})"


def _write_whole(path: Path, text: str) -> None:
    """Write a text file with `_replace_whole` (never half a file)."""
    _replace_whole(path, lambda f: f.write(text.encode()))


def _replace_whole(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write a file under a temporary name of its own in the same folder (two processes
    never share one), flush it to the disk, put it in place and flush the folder: after a
    crash or a power loss the file is the old one or the new one, each whole."""
    while True:
        temporary = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:  # 0o666 less the umask, as open() gives
            fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with open(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        with suppress(OSError):
            temporary.unlink()
        raise
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """Flush a folder's entries (a file put in place) to the disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as error:
        if error.errno != errno.EINVAL:  # a file system that cannot flush a folder
            raise
    finally:
        os.close(fd)


@contextmanager
def quieted_logs() -> Iterator[None]:
    """Log lines below CRITICAL off in this process while a sweep runs: every failure is a
    row of the table, and a cluster's start and stop are no news. Process-wide, because
    Dask sets levels on its own child loggers and its client runs a tornado event loop
    in another thread: after a Ctrl-C, `distributed.utils.sync` cancels its future from a
    loop callback, and when that ran while the client closed, `tornado.application`
    logged the callback's failure with a traceback (seen once in a CI run of the
    interrupted-sweep test)."""
    previous = logging.root.manager.disable
    logging.disable(logging.ERROR)
    try:
        yield
    finally:
        logging.disable(previous)


def _bar(total: int, shown: bool) -> Any:
    if not shown or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, smoothing=0.1)


def _serial(study: Study, system: SystemSpec, pending: list[Run], keep_series: bool,
            finish: Callable[[Run, Outcome], None], bar: Any) -> None:
    instances = KeptInstances()
    try:
        for run in pending:
            try:
                outcome = execute(system, study, run, instances, keep_series)
            except Exception as error:  # as a worker's task would: the run failed
                outcome = Outcome("failed", f"{type(error).__name__}: {error}")
            if outcome.status == "interrupted":  # Ctrl-C inside the run
                raise KeyboardInterrupt
            finish(run, outcome)
            if bar is not None:
                bar.update()
    finally:
        instances.close()


@contextmanager
def _connected(packed: SystemBundle, serial: bool, workers: int | None,
               scheduler: str | None) -> Iterator[Any]:
    """The Dask client of the sweep (None for a serial one): an embedded LocalCluster or
    the scheduler at ``scheduler``, its workers given the system (`SystemOnWorker`).
    Entered before the sweep touches its folder, so that a scheduler that cannot be
    reached is a StudyError with nothing written; closed when the sweep ends."""
    if serial:
        yield None
        return
    from distributed import Client

    with quieted_logs():
        cluster = _local_cluster(workers) if scheduler is None else None
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout=20)
        except (OSError, TimeoutError) as error:
            if cluster is not None:
                cluster.close()
            where = scheduler or "the local cluster"
            raise StudyError(f"cannot reach the Dask scheduler at {where}: {error}") from None
    try:
        with quieted_logs():
            plugin = SystemOnWorker(packed)
            client.register_plugin(plugin, name=plugin.name)
        yield client
    finally:
        with quieted_logs():
            client.close()
            if cluster is not None:
                cluster.close()


def _local_cluster(workers: int | None) -> Any:
    from distributed import LocalCluster

    # worker processes start with SIGINT blocked (they inherit the mask): a Ctrl-C during
    # the start is delivered here once it is unblocked
    blocked = threading.current_thread() is threading.main_thread()
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        # the scheduler's HTTP server on a free port: another cluster may hold 8787
        return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                            processes=True, dashboard_address=":0",
                            silence_logs=logging.CRITICAL)
    finally:
        if blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _distributed(client: Any, study: Study, packed: SystemBundle, pending: list[Run],
                 keep_series: bool, finish: Callable[[Run, Outcome], None], bar: Any) -> None:
    from distributed import KilledWorker, as_completed

    name = SystemOnWorker(packed).name
    futures = {}
    for run in pending:
        future = client.submit(_execute_on_worker, name, study, run, keep_series,
                               key=f"maglev-run-{run.run_id}", pure=False)
        futures[future] = run
    try:
        for future in as_completed(futures):
            run = futures[future]
            try:
                outcome = future.result()
            except Exception as error:  # the worker died too often, or the task broke
                status = "lost" if isinstance(error, KilledWorker) else "failed"
                outcome = Outcome(status, f"{type(error).__name__}: {error}")
            finish(run, outcome)
            if bar is not None:
                bar.update()
    finally:  # (cancelling finished runs too made the scheduler log a line for each)
        unfinished = [future for future in futures if not future.done()]
        if unfinished:
            with quieted_logs():
                client.cancel(unfinished)


@contextmanager
def dask_processes(folder: Path, workers: int = 2) -> Iterator[str]:
    """A cluster on this machine as a real one runs: `dask scheduler` and `dask worker
    --nworkers N --nthreads 1` as processes of their own on 127.0.0.1 (their log in
    ``folder``); yields the scheduler's address for ``scheduler=``, ends them after."""
    from distributed import Client

    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
    file = folder / "scheduler.json"
    with open(folder / "cluster.log", "w") as log:
        processes = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--no-dashboard", "--scheduler-file", str(file)],
                                      stdout=log, stderr=log)]
        try:
            deadline = clock.monotonic() + 60
            while not file.exists() and clock.monotonic() < deadline:
                clock.sleep(0.1)
            processes.append(subprocess.Popen(
                [dask, "worker", "--scheduler-file", str(file), "--nworkers", str(workers),
                 "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                stdout=log, stderr=log))
            with Client(scheduler_file=str(file), timeout=60) as client:
                client.wait_for_workers(workers, timeout=60)
                address = client.scheduler.address
            yield address
        finally:
            for p in reversed(processes):
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()


def summary_lines(study: Study, summary: SweepSummary) -> list[str]:
    """What the sweep found: counts, each metric's spread and its worst run."""
    rows = summary.rows
    ok = [r for r in rows if r["status"] == "completed"]
    lines = [f"{len(rows)} of {summary.total} runs in the table: {len(ok)} completed, "
             f"{len(rows) - len(ok)} failed ({summary.ran} run now, {summary.skipped} "
             f"finished before)"]
    if summary.set_aside:
        lines.append(set_aside_line(summary.set_aside))
    for r in summary.failed[:5]:
        lines.append(f"  failed {r['run_id']} ({_factors(study, r)}): {r['status']}: "
                     f"{str(r['message']).splitlines()[0][:160]}")
    for m in study.metrics:
        values = [(r[m.column], r) for r in ok if isinstance(r.get(m.column), (int, float))]
        if not values:
            continue
        x = np.array([v for v, _ in values], dtype=float)
        finite = x[np.isfinite(x)]
        worse_high = METRICS[m.metric].worse_with(m.options) == "higher"
        value, row = (max if worse_high else min)(values, key=lambda p: p[0])
        spread = (f"min {np.min(finite):.4g}, median {np.median(finite):.4g}, "
                  f"p99 {np.percentile(finite, 99):.4g}, max {np.max(finite):.4g}"
                  if len(finite) else "no finite value")
        unit = METRICS[m.metric].unit_with(m.options)
        lines.append(f"  {m.column} [{unit or 'as its variable'}]: {spread}; worst "
                     f"{value:.4g} at {_factors(study, row)}")
    return lines


def set_aside_line(reasons: dict[str, int]) -> str:
    """How many rows of the table found were set aside, and why, in one line."""
    why = ", ".join(f"{n} {kind}" for kind, n in sorted(reasons.items()))
    return (f"  {sum(reasons.values())} row(s) of the table found were set aside into "
            f"{SET_ASIDE} and run again: {why}")


def _factors(study: Study, row: dict[str, Any]) -> str:
    return ", ".join(f"{f.variable}={_short(row.get(f.variable))}" for f in study.factors)


def _short(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) and math.isfinite(value) else str(value)
