"""Results on disk: a CSV (names row, units row, values) and a JSON sidecar of metadata.

Files are written to temporary names and renamed, so a reader never sees half a file.
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .master import RunResult


@dataclass
class LoadedResult:
    """A result read back: columns by name, their units, the metadata."""

    names: list[str]
    units: dict[str, str]
    columns: dict[str, np.ndarray]
    metadata: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", newline="") as f:
        write(f)
    os.replace(tmp, path)


def write_result(result: RunResult, folder: Path, stem: str) -> dict[str, Path]:
    """Write `stem.csv` and `stem.json` into folder; return their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = folder / f"{stem}.csv", folder / f"{stem}.json"

    def write_csv(f: Any) -> None:
        writer = csv.writer(f)
        writer.writerow(result.names)
        writer.writerow(result.units)
        np.savetxt(f, result.data, delimiter=",", fmt="%.12g")

    _atomic(csv_path, write_csv)
    meta = {**result.metadata, "columns": dict(zip(result.names, result.units)),
            "csv": csv_path.name, "partial": not result.completed}
    _atomic(json_path, lambda f: json.dump(meta, f, indent=2))
    return {"csv": csv_path, "json": json_path}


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
    data = np.loadtxt(path, delimiter=",", skiprows=2, ndmin=2)
    if data.size and data.shape[1] != len(names):
        raise ValueError(f"{path}: {data.shape[1]} columns but {len(names)} names")
    meta_path = path.with_suffix(".json")
    metadata = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    columns = {n: data[:, i] if data.size else np.array([]) for i, n in enumerate(names)}
    return LoadedResult(names, dict(zip(names, units)), columns, metadata)
