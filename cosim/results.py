"""Results on disk: a CSV (names row, units row, values), a JSON sidecar of metadata and
optionally a PNG.

A completed run is `STEM.csv`, `STEM.json` (and `STEM.png`); a run that stopped early (an
FMU failed, Ctrl-C) is `STEM.partial.csv`, `.json` (and `.png`), so it never replaces a
complete result. The files are written under temporary names and renamed once all of them
are written: a reader never sees half a file, and the files of a STEM come from one run.
"""
from __future__ import annotations

import csv
import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .errors import UsageError
from .interrupts import held_interrupts

if TYPE_CHECKING:  # (only for annotations: the plot worker imports this module, and the
    from .master import RunResult  # master's imports cost it 60 ms)

KINDS = ("csv", "json", "png")


class ResultFolderError(UsageError):
    """Results cannot be written into the folder."""


@dataclass
class LoadedResult:
    """A result read back: columns by name, their units, the metadata."""

    names: list[str]
    units: dict[str, str]
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def column(self, name: str) -> np.ndarray:
        """A column by name (as `RunResult.column`)."""
        return self.columns[name]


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


def as_loaded(result: RunResult) -> LoadedResult:
    """A run's result in the form `load_result` gives, without the round trip to disk."""
    columns = {n: result.data[:, i] for i, n in enumerate(result.names)}
    return LoadedResult(list(result.names), dict(zip(result.names, result.units)), columns,
                        dict(result.metadata))


def _write_csv(result: RunResult, path: Path) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(result.names)
        writer.writerow(result.units)
        np.savetxt(f, result.data, delimiter=",", fmt="%.12g")


def _write_json(result: RunResult, path: Path, csv_name: str) -> None:
    meta = {**result.metadata, "columns": dict(zip(result.names, result.units)),
            "csv": csv_name, "partial": not result.completed}
    path.write_text(json.dumps(meta, indent=2))


def write_result(result: RunResult, folder: Path, stem: str,
                 plot: Callable[[Path], Any] | None = None) -> dict[str, Path]:
    """Write the result into folder (see the module docstring); return the paths written.

    ``plot(path)``, if given, writes the PNG. An older PNG of the same names that this
    call does not replace is removed, and so are, for a completed result, the
    `stem.partial.*` of an earlier run. On any error (or Ctrl-C) before the renames the
    temporary files are removed and nothing is renamed.
    """
    folder.mkdir(parents=True, exist_ok=True)
    paths = result_paths(folder, stem, result.completed)
    writers: dict[str, Callable[[Path], Any]] = {
        "csv": lambda p: _write_csv(result, p),
        "json": lambda p: _write_json(result, p, paths["csv"].name)}
    if plot is not None:
        writers["png"] = plot
    temporary = {kind: paths[kind].with_name(f".{paths[kind].name}.tmp") for kind in writers}
    try:
        for kind, write in writers.items():
            write(temporary[kind])
        # all renames or none; a Ctrl-C during them comes too late to stop anything
        with held_interrupts():
            for kind in ("csv", "png", "json"):
                if kind in temporary:
                    os.replace(temporary[kind], paths[kind])
            stale = [paths[kind] for kind in KINDS if kind not in writers]
            if result.completed:
                stale += result_paths(folder, stem, False).values()
            for path in stale:
                path.unlink(missing_ok=True)
    finally:
        for path in temporary.values():
            path.unlink(missing_ok=True)
    return {kind: paths[kind] for kind in writers}


def load_result(path: str | Path) -> LoadedResult:
    """Read a result CSV (or its JSON sidecar's CSV) back."""
    path = Path(path)
    if path.suffix == ".json":
        path = path.with_suffix(".csv")
    if not path.is_file():
        raise FileNotFoundError(f"no result at {path}")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            names, units = next(reader), next(reader)
        except StopIteration:
            raise ValueError(f"{path} is not a result file (no header rows)") from None
    with warnings.catch_warnings():  # a run stopped before its first row has none
        warnings.filterwarnings("ignore", "loadtxt: input contained no data")
        data = np.loadtxt(path, delimiter=",", skiprows=2, ndmin=2)
    if data.size and data.shape[1] != len(names):
        raise ValueError(f"{path}: {data.shape[1]} columns but {len(names)} names")
    meta_path = path.with_suffix(".json")
    metadata = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    columns = {n: data[:, i] if data.size else np.array([]) for i, n in enumerate(names)}
    return LoadedResult(names, dict(zip(names, units)), columns, metadata)
