"""Results on disk: the time series (a CSV as FMPy writes it, or a MATLAB .mat file), a
JSON sidecar of metadata and optionally a PNG.

- `STEM.csv`: one header row of names (quoted, as `fmpy.util.write_csv` writes it), then
  one row of numbers per recorded point (12 significant digits; Real columns always with a
  decimal point or exponent, Integers and Booleans as whole numbers); `fmpy.util.read_csv`,
  `pandas.read_csv` and spreadsheets read it as it is.
- `STEM.mat` (``data_format="mat"``, `maglev run --format mat`): one column vector per
  variable, its name made a valid MATLAB name (`plant.d[1]` -> `plant_d_1_`), plus the cell
  arrays `names` (the original names, in column order), `variables` (the MATLAB names) and
  `units`; compressed, full double precision.
- `STEM.json`: status, step, FMUs, ... and `columns` (name -> unit), `descriptions` (name ->
  the variable's description) and the data file's name (under `csv` or `mat`).

A completed run is `STEM.csv` (or `.mat`), `STEM.json` (and `STEM.png`); a run that stopped
early (an FMU failed, Ctrl-C) is `STEM.partial.*`, so it never replaces a complete result.
The files are written under temporary names and renamed once all of them are written: a
reader never sees half a file, and the files of a STEM come from one run. `load_result`
also reads the CSVs of earlier versions (a second row of units).
"""
from __future__ import annotations

import csv
import json
import os
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .errors import UsageError, require
from .interrupts import held_interrupts

if TYPE_CHECKING:  # (only for annotations: the plot worker imports this module, and does
    from .master import RunResult  # not need the master's imports)

#: the formats of the time series
FORMATS = ("csv", "mat")
KINDS = (*FORMATS, "json", "png")
#: the .mat file's own variables beside the columns
MAT_TABLES = ("names", "variables", "units")


class ResultFolderError(UsageError):
    """Results cannot be written into the folder."""


class ResultFileError(UsageError):
    """A result file is missing or is not one; the message names it."""


@dataclass
class Result:
    """A run's recorded time series: ``names`` ("time" first, then "component.variable"),
    ``units`` (name -> unit), ``columns`` (name -> values) and ``metadata`` (the JSON
    sidecar: status, step, scenario, FMUs, ...)."""

    names: list[str]
    units: dict[str, str]
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.column(name)

    def column(self, name: str) -> np.ndarray:
        """The values of ``name`` (in its unit, `units[name]`), one per recorded point."""
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"{name!r} is not in the result (names: "
                           f"{', '.join(self.names)})") from None

    @property
    def status(self) -> str:
        """"completed", the FMI status that stopped the run, or "interrupted"."""
        return str(self.metadata.get("status", "unknown"))

    @property
    def message(self) -> str:
        """Why the run stopped early ("" for a completed run)."""
        return str(self.metadata.get("message", ""))

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    def to_pandas(self) -> Any:
        """A `pandas.DataFrame`: index "time" (s), a column per recorded variable; the
        units in ``frame.attrs["units"]`` (name -> unit), the status in
        ``frame.attrs["status"]``. Needs pandas (`MissingDependency` without it)."""
        pandas = require("pandas", "Result.to_pandas()")
        frame = pandas.DataFrame({n: self.columns[n] for n in self.names if n != "time"},
                                 index=pandas.Index(self.columns["time"], name="time"))
        frame.attrs["units"] = dict(self.units)
        frame.attrs["status"] = self.status
        return frame


#: the name the plot, the plot worker and earlier code know a loaded result by
LoadedResult = Result


def check_folder(folder: Path) -> None:
    """Raise `ResultFolderError` (naming the folder and why) unless files can be created
    in ``folder``, or in the nearest existing folder above it. Writes nothing."""
    for existing in (folder, *folder.parents):
        try:
            if existing.exists():
                break
        except OSError as error:
            raise ResultFolderError(f"{folder}: cannot look at {existing} "
                                    f"({error.strerror})") from None
    if not existing.is_dir():
        raise ResultFolderError(f"{folder}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing, prefix=".maglev-probe-"):
            pass
    except OSError as error:
        raise ResultFolderError(f"{folder}: cannot create files in {existing} "
                                f"({error.strerror})") from None


def result_paths(folder: Path, stem: str, completed: bool = True) -> dict[str, Path]:
    """Where a result goes: `stem.*`, or `stem.partial.*` for a run that stopped early."""
    tag = "" if completed else ".partial"
    return {kind: folder / f"{stem}{tag}.{kind}" for kind in KINDS}


def as_loaded(result: RunResult) -> Result:
    """A run's result in the form `load_result` gives, without the round trip to disk."""
    columns = {n: result.data[:, i] for i, n in enumerate(result.names)}
    return Result(list(result.names), dict(zip(result.names, result.units)), columns,
                  {**result.metadata, "status": result.status, "message": result.message})


def _write_csv(result: RunResult, path: Path) -> None:
    with open(path, "w", newline="") as f:
        csv.writer(f, quoting=csv.QUOTE_ALL, lineterminator="\n").writerow(result.names)
        np.savetxt(f, result.data, delimiter=",", fmt=csv_formats(result.units, result.data))


def csv_formats(units: list[str], data: np.ndarray) -> list[str]:
    """A number format per column: 12 significant digits, and a Real column (one with a
    unit; Integers and Booleans have none) of whole numbers only with ".0", so that
    pandas reads every Real column as floats (and Integers, Booleans as integers)."""
    formats = []
    for unit, column in zip(units, data.T):
        whole = (np.isfinite(column).all() and np.all(column == np.round(column))
                 and np.all(np.abs(column) < 1e15))
        formats.append("%.1f" if unit and whole else "%.12g")
    return formats


def matlab_names(names: list[str]) -> list[str]:
    """Valid, distinct MATLAB variable names for ``names``: other characters than letters,
    digits and _ become _, a name starts with a letter, is at most 63 characters long and
    is none of `MAT_TABLES`."""
    taken: set[str] = set(MAT_TABLES)
    out = []
    for name in names:
        valid = re.sub(r"[^0-9A-Za-z_]", "_", name)
        valid = (valid if valid[:1].isalpha() else f"x{valid}")[:63]
        candidate, n = valid, 1
        while candidate in taken:
            n += 1
            candidate = f"{valid[:63 - len(str(n)) - 1]}_{n}"
        taken.add(candidate)
        out.append(candidate)
    return out


def _write_mat(result: RunResult, path: Path) -> None:
    io = require("scipy.io", "a .mat result")
    variables = matlab_names(result.names)
    contents: dict[str, Any] = {v: result.data[:, i] for i, v in enumerate(variables)}
    for table, values in zip(MAT_TABLES, (result.names, variables, result.units)):
        contents[table] = np.array(values, dtype=object)
    with open(path, "wb") as f:  # (a file, not a name: savemat would append ".mat")
        io.savemat(f, contents, oned_as="column", do_compression=True)


def _write_json(result: RunResult, path: Path, data_kind: str, data_name: str) -> None:
    meta = {**result.metadata, "status": result.status, "message": result.message,
            "columns": dict(zip(result.names, result.units)),
            data_kind: data_name, "partial": not _whole(result)}
    path.write_text(json.dumps(meta, indent=2))


def write_result(result: RunResult, folder: Path, stem: str,
                 plot: Callable[[Path], Any] | None = None,
                 data_format: str = "csv") -> dict[str, Path]:
    """Write the result into folder (see the module docstring); return the paths written.

    ``data_format`` is one of `FORMATS`. ``plot(path)``, if given, writes the PNG. Older
    files of the same names that this call does not replace (the other format, a PNG)
    are removed, and so are, for a completed result, the `stem.partial.*` of an earlier
    run. On any error (or Ctrl-C) before the renames the temporary files are removed and
    nothing is renamed.
    """
    if data_format not in FORMATS:
        raise UsageError(f"data_format must be one of {FORMATS}, got {data_format!r}")
    folder.mkdir(parents=True, exist_ok=True)
    whole = _whole(result)
    paths = result_paths(folder, stem, whole)
    write_data = _write_csv if data_format == "csv" else _write_mat
    writers: dict[str, Callable[[Path], Any]] = {
        data_format: lambda p: write_data(result, p),
        "json": lambda p: _write_json(result, p, data_format, paths[data_format].name)}
    if plot is not None:
        writers["png"] = plot
    temporary = {kind: paths[kind].with_name(f".{paths[kind].name}.tmp") for kind in writers}
    try:
        for kind, write in writers.items():
            write(temporary[kind])
        # all renames or none; a Ctrl-C during them comes too late to stop anything
        with held_interrupts():
            for kind in (*FORMATS, "png", "json"):
                if kind in temporary:
                    os.replace(temporary[kind], paths[kind])
            stale = [paths[kind] for kind in KINDS if kind not in writers]
            if whole:
                stale += result_paths(folder, stem, False).values()
            for path in stale:
                path.unlink(missing_ok=True)
    finally:
        for path in temporary.values():
            path.unlink(missing_ok=True)
    return {kind: paths[kind] for kind in writers}


def _whole(result: RunResult) -> bool:
    """Did the run end as planned: completed, or stopped by its observer (a live session
    ended from its page)?"""
    return result.status in ("completed", "stopped")


def load_result(path: str | Path) -> Result:
    """Read a result back: its CSV or .mat file, or its JSON sidecar (which names the
    data file). Units come from the sidecar (or, in a CSV of an earlier version, from its
    second row). Raises `ResultFileError` naming the file when it is missing or is not a
    result."""
    path = Path(path)
    metadata: dict[str, Any] = {}
    if path.suffix == ".json":
        metadata = _read_json(path)
        data_name = next((metadata[k] for k in FORMATS if isinstance(metadata.get(k), str)),
                         path.with_suffix(".csv").name)
        path = path.with_name(data_name)
    elif path.with_suffix(".json").is_file():
        metadata = _read_json(path.with_suffix(".json"))
    if not path.is_file():
        raise ResultFileError(f"no result at {path}")
    names, units, data = _read_mat(path) if path.suffix == ".mat" else _read_csv(path)
    units = {**units, **metadata.get("columns", {})}
    columns = {n: data[:, i] if data.size else np.array([]) for i, n in enumerate(names)}
    return Result(names, {n: str(units.get(n, "")) for n in names}, columns, metadata)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        metadata = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ResultFileError(f"{path} is not a result's metadata: {error}") from None
    if not isinstance(metadata, dict):
        raise ResultFileError(f"{path} is not a result's metadata (not an object)")
    return metadata


def _read_csv(path: Path) -> tuple[list[str], dict[str, str], np.ndarray]:
    """Names, units (only a CSV of an earlier version has them: its second row) and rows."""
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            names = next(reader, [])
            second = next(reader, [])
        if not names:
            raise ResultFileError(f"{path} is not a result file (no header row)")
        units_row = bool(second) and not _numbers(second)
        with warnings.catch_warnings():  # a run stopped before its first row has none
            warnings.filterwarnings("ignore", "loadtxt: input contained no data")
            data = np.loadtxt(path, delimiter=",", skiprows=2 if units_row else 1, ndmin=2)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ResultFileError(f"{path} is not a result file: {error}") from None
    if data.size and data.shape[1] != len(names):
        raise ResultFileError(f"{path}: {data.shape[1]} columns but {len(names)} names")
    return names, dict(zip(names, second)) if units_row else {}, data


def _numbers(row: list[str]) -> bool:
    try:
        [float(cell) for cell in row]
    except ValueError:
        return False
    return True


def _read_mat(path: Path) -> tuple[list[str], dict[str, str], np.ndarray]:
    io = require("scipy.io", "a .mat result")
    try:
        contents = io.loadmat(path)
        names, variables, units = ([str(np.ravel(cell)[0]) if np.size(cell) else ""
                                    for cell in np.ravel(contents[table])]
                                   for table in MAT_TABLES)
        columns = [np.ravel(contents[v]).astype(float) for v in variables]
    except (OSError, ValueError, KeyError, NotImplementedError) as error:
        raise ResultFileError(f"{path} is not a result file of maglev-cosim: "
                              f"{type(error).__name__} {error}") from None
    data = np.column_stack(columns) if columns and len(columns[0]) else np.empty((0, 0))
    return names, dict(zip(names, units)), data
