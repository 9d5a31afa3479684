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
  table is rewritten in run order at the end with the last row of each run.
- ``study.json``: the study, its file's text, the seed, the system's digest and its FMUs'
  GUIDs, the versions of Python and the packages, and the counts.
- ``summary.png``: each metric over the factor (1 factor), a heat map (2 factors) or a
  histogram with percentiles (random samples, or more factors).
- ``series/RUN_ID.csv`` and ``.json``: the time series, only with ``keep_series``.

A run that fails (an FMU discards or errs, a value is refused, a metric has no data) is
a row with its status and message; a run whose worker dies is moved to another worker
by the scheduler (up to its `allowed-failures`, then it is a "lost" row). One run never
stops the sweep.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import os
import platform
import shutil
import signal
import sys
import tempfile
import threading
import time as clock
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

from .fmu import KeptInstances
from .master import ConfigurationError, RunResult, simulate
from .metrics import METRICS, MetricError
from .study import Run, Study, StudyError, scenario_digest
from .system import PRODUCT_SYSTEM, SystemFileError, SystemSpec, load_system

TABLE, METADATA, FIGURE = "runs.csv", "study.json", "summary.png"
TEXT = ("run_id", "status", "message")  # the table's columns that are never numbers
#: statuses of rows that --resume runs again
RETRIED = ("lost",)


# ----- the system as bytes, for workers anywhere -----
@dataclass(frozen=True)
class SystemBundle:
    """The system as an .ssp archive in memory, with a digest of its contents."""

    digest: str
    archive: bytes
    guids: dict[str, str]
    outputs: frozenset[str]  # "component.variable" of the numeric outputs


def bundle(system: SystemSpec) -> SystemBundle:
    """Zip the system's .ssd and FMUs (at their paths relative to the .ssd)."""
    from fmpy import read_model_description

    path = Path(system.path)
    root = (Path(system._scratch.name) if path.suffix == ".ssp"  # unpacked by load_system
            else path if path.is_dir() else path.parent)
    ssd = (path if path.suffix == ".ssd" else root / "SystemStructure.ssd").read_bytes()
    digest = hashlib.sha256(ssd)
    buffer = io.BytesIO()
    guids, outputs = {}, set()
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
    return SystemBundle(digest.hexdigest(), buffer.getvalue(), guids, frozenset(outputs))


def check_recorded(system: SystemBundle, study: Study) -> None:
    """Every output a metric reads is a numeric output of the system (else StudyError
    before any run)."""
    for m in study.metrics:
        for name in METRICS[m.metric].variables(m.options):
            if name not in system.outputs:
                raise StudyError(f"metric {m.column} reads {name}, which is not a numeric "
                                 f"output of the system")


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
        result = simulate(system, study.scenario, overrides=study.overrides(run),
                          stop_time=study.stop_time, step=study.step, plot=[],
                          record=None if keep_series else study.recorded(),
                          instances=instances)
    except ConfigurationError as error:
        return Outcome("failed", str(error), wall_seconds=clock.perf_counter() - started)
    outcome = Outcome(result.status if not result.completed else "completed", result.message,
                      series=result if keep_series else None)
    if result.completed:
        try:
            outcome.metrics = {m.column: METRICS[m.metric](result, **m.options)
                               for m in study.metrics}
        except MetricError as error:
            outcome.status, outcome.message = "failed", f"metric: {error}"
    outcome.wall_seconds = clock.perf_counter() - started
    return outcome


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
    """The columns and rows of a result table (cells as numbers where they are; a
    metric a failed run lacks is None)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        rows = [{name: cell if name in TEXT else None if cell == "" else _parsed(cell)
                 for name, cell in zip(header, line)} for line in reader if line]
    return header, rows


class Table:
    """runs.csv, appended row by row (flushed), rewritten in run order at the end."""

    def __init__(self, path: Path, columns: list[str], resume: bool) -> None:
        self.path, self.columns = path, columns
        self.rows: dict[str, dict[str, Any]] = {}
        if path.exists():
            header, rows = read_table(path)
            if rows and not resume:
                raise StudyError(f"{path} holds a sweep's table already; --resume finishes "
                                 f"it, or choose another --out")
            if header != columns:
                raise StudyError(f"{path} has other columns than this study "
                                 f"({', '.join(header)}); choose another --out")
            self.rows = {row["run_id"]: row for row in rows}
        self.file = open(path, "a" if self.rows else "w", newline="")
        self.writer = csv.writer(self.file)
        if not self.rows:
            self.writer.writerow(columns)
            self.file.flush()

    def finished(self) -> set[str]:
        return {i for i, row in self.rows.items() if row["status"] not in RETRIED}

    def append(self, row: dict[str, Any]) -> None:
        self.writer.writerow([_cell(row.get(c, "")) if row.get(c) is not None else ""
                              for c in self.columns])
        self.file.flush()
        self.rows[row["run_id"]] = row

    def close(self, order: list[str]) -> None:
        """Rewrite the table with one row per run in run order."""
        self.file.close()
        temporary = self.path.with_name(f".{self.path.name}.tmp")
        with open(temporary, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.columns)
            position = {run_id: k for k, run_id in enumerate(order)}
            for run_id in sorted(self.rows, key=lambda i: position.get(i, -1)):
                row = self.rows[run_id]
                writer.writerow([_cell(row[c]) if row.get(c) is not None else ""
                                 for c in self.columns])
        os.replace(temporary, self.path)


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
                               "unit": METRICS[m.metric].unit} for m in study.metrics},
        "system": str(system_path), "system_digest": system.digest, "fmus": system.guids,
        "versions": versions(), "where": where, "state": state,
        "runs": summary.total, "skipped_as_finished": summary.skipped, "ran": summary.ran,
        "counts": counts, "written": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def sweep(study: Study, out: Path, *, workers: int | None = None, scheduler: str | None = None,
          serial: bool = False, resume: bool = False, keep_series: bool = False,
          system_path: str | Path | None = None, progress: bool = False,
          on_row: Callable[[dict[str, Any]], None] | None = None) -> SweepSummary:
    """Run the study's runs (see the module docstring) and write the table, metadata and
    figure into ``out``. Ctrl-C stops it with every finished row kept (``interrupted``)."""
    path = Path(system_path or study.scenario.system or PRODUCT_SYSTEM)
    system = load_system(path)
    packed = bundle(system)
    check_recorded(packed, study)
    runs = study.runs(packed.digest)
    order = [r.run_id for r in runs]
    out.mkdir(parents=True, exist_ok=True)
    table = Table(out / TABLE, columns_of(study), resume)
    done = table.finished()
    pending = [r for r in runs if r.run_id not in done]
    summary = SweepSummary(len(runs), skipped=len(runs) - len(pending))
    where = "serial" if serial else scheduler or f"LocalCluster({workers or os.cpu_count()})"

    def write_metadata(state: str) -> None:
        summary.rows = [table.rows[i] for i in order if i in table.rows]
        (out / METADATA).write_text(json.dumps(_metadata(study, packed, path, where, summary,
                                                         state), indent=2))

    def finish(run: Run, outcome: Outcome) -> None:
        row = _row(run, outcome)
        if outcome.series is not None:
            from .results import write_result
            write_result(outcome.series, out / "series", run.run_id)
        table.append(row)
        summary.ran += 1
        if on_row is not None:
            on_row(row)

    write_metadata("running")
    bar = _bar(len(pending), progress)
    try:
        with quieted_logs():
            if serial:
                _serial(study, system, pending, keep_series, finish, bar)
            else:
                _distributed(study, packed, pending, keep_series, finish, bar, workers,
                             scheduler)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        if bar is not None:
            bar.close()
        table.close(order)
        write_metadata("interrupted" if summary.interrupted else "finished")
    if summary.rows and not summary.interrupted:
        from .plot import plot_study
        plot_study(study, summary.rows, out / FIGURE)
    return summary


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


def _distributed(study: Study, packed: SystemBundle, pending: list[Run], keep_series: bool,
                 finish: Callable[[Run, Outcome], None], bar: Any, workers: int | None,
                 scheduler: str | None) -> None:
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        # worker processes start with SIGINT blocked (they inherit the mask): a Ctrl-C
        # during the start is delivered here once it is unblocked
        blocked = threading.current_thread() is threading.main_thread()
        if blocked:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            # the scheduler's HTTP server on a free port: another cluster may hold 8787
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.CRITICAL)
        finally:
            if blocked:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        client = Client(cluster if cluster is not None else scheduler, timeout=20)
    except (OSError, TimeoutError) as error:
        if cluster is not None:
            cluster.close()
        where = scheduler or "the local cluster"
        raise StudyError(f"cannot reach the Dask scheduler at {where}: {error}") from None
    try:
        plugin = SystemOnWorker(packed)
        client.register_plugin(plugin, name=plugin.name)
        futures = {}
        for run in pending:
            future = client.submit(_execute_on_worker, plugin.name, study, run, keep_series,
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
        finally:
            client.cancel(list(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def summary_lines(study: Study, summary: SweepSummary) -> list[str]:
    """What the sweep found: counts, each metric's spread and its worst run."""
    rows = summary.rows
    ok = [r for r in rows if r["status"] == "completed"]
    lines = [f"{len(rows)} of {summary.total} runs in the table: {len(ok)} completed, "
             f"{len(rows) - len(ok)} failed ({summary.ran} run now, {summary.skipped} "
             f"finished before)"]
    for r in summary.failed[:5]:
        lines.append(f"  failed {r['run_id']} ({_factors(study, r)}): {r['status']}: "
                     f"{str(r['message']).splitlines()[0][:160]}")
    for m in study.metrics:
        values = [(r[m.column], r) for r in ok if isinstance(r.get(m.column), (int, float))]
        if not values:
            continue
        x = np.array([v for v, _ in values], dtype=float)
        finite = x[np.isfinite(x)]
        worse_high = METRICS[m.metric].worse == "higher"
        value, row = (max if worse_high else min)(values, key=lambda p: p[0])
        spread = (f"min {np.min(finite):.4g}, median {np.median(finite):.4g}, "
                  f"p99 {np.percentile(finite, 99):.4g}, max {np.max(finite):.4g}"
                  if len(finite) else "no finite value")
        unit = METRICS[m.metric].unit
        lines.append(f"  {m.column} [{unit or 'as its variable'}]: {spread}; worst "
                     f"{value:.4g} at {_factors(study, row)}")
    return lines


def _factors(study: Study, row: dict[str, Any]) -> str:
    return ", ".join(f"{f.variable}={_short(row.get(f.variable))}" for f in study.factors)


def _short(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) and math.isfinite(value) else str(value)
