"""Results of the plant's costly set-up computations, kept on disk between processes.

A stepper's matrices (`integrator`: four balanced matrix exponentials) and the rest on
the skids (`model.Plant.reset`: a root search) depend only on numbers the plant is
built from. `get` keeps them in `STORE`, one file per digest of those numbers, so that a
later process reads them (about 1 ms) instead of importing scipy (0.17 s for
scipy.linalg, 0.3-0.6 s for scipy.optimize) and computing them again. Read back, they
are the computed arrays bit for bit. A file that does not hold finite float64 arrays of
the expected shapes is computed again and replaced; where `STORE` cannot be written,
nothing is kept. The FMU carries those of its default parameters, written when it is
built, and reads them into memory once (`remember`) with `STORE` unset: it writes
nothing where it runs, and needs its unpack folder only while it imports (a host may
delete the folder of an instance it freed while others of the build run on). The files
of one computation are the same bytes in every build (no time stamps), so that builds
are reproducible.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

#: the folder of the kept results, or None: nothing is kept (computed every time)
STORE: Path | None = None
#: at most this many files are kept (about 30 kB each): a sweep over the plant's
#: parameters makes new ones for each run, and beyond this they are computed, not kept
MAX_FILES = 2000
_MEMORY: dict[str, dict[str, np.ndarray]] = {}  # read by `remember`, by digest


def remember(folder: Path) -> int:
    """Read the results kept in ``folder`` into memory, where `get` finds them first;
    how many are remembered."""
    for path in sorted(folder.glob("*.npz")):
        try:
            with np.load(path, allow_pickle=False) as file:
                _MEMORY[path.stem] = {name: file[name] for name in file.files}
        except Exception:  # unreadable: computed when asked for
            continue
    return len(_MEMORY)


def _valid(found: dict[str, np.ndarray], shapes: dict[str, tuple[int, ...]]) -> bool:
    return all(name in found and found[name].shape == shape
               and found[name].dtype == np.float64 and np.isfinite(found[name]).all()
               for name, shape in shapes.items())


def get(key: bytes, shapes: dict[str, tuple[int, ...]],
        compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays ``compute()`` returns (named and shaped as in ``shapes``) for the
    numbers ``key`` encodes: remembered, read from `STORE` where kept, else computed
    (and kept in `STORE`)."""
    digest = hashlib.sha256(key).hexdigest()
    remembered = _MEMORY.get(digest)
    if remembered is not None and _valid(remembered, shapes):
        return {name: remembered[name].copy() for name in shapes}
    if STORE is None:
        return compute()
    path = STORE / f"{digest}.npz"
    try:
        with np.load(path, allow_pickle=False) as file:
            found = {name: file[name] for name in shapes}
        if _valid(found, shapes):
            return found
    except Exception:  # none kept, or unreadable: computed again
        pass
    computed = compute()
    _keep(path, computed)
    return computed


def digest_of(*arrays: np.ndarray) -> bytes:
    """The exact bytes of ``arrays`` (float64) with their shapes, for a `get` key."""
    parts = [repr([a.shape for a in arrays]).encode()]
    parts += [np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in arrays]
    return b"".join(parts)


def _keep(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` whole, under a temporary name renamed at the end (a
    reader sees all or nothing); where the folder cannot be written or holds `MAX_FILES`
    files, nothing."""
    temporary: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if sum(1 for _ in os.scandir(path.parent)) >= MAX_FILES:
            return
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as f:
            temporary = Path(f.name)
            _write_npz(f, arrays)
        os.replace(temporary, path)
    except OSError:
        if temporary is not None:
            temporary.unlink(missing_ok=True)


def _write_npz(file: Any, arrays: dict[str, np.ndarray]) -> None:
    """What ``np.savez`` writes, but with a fixed time stamp on each entry (savez stamps
    the time of writing), in name order."""
    with zipfile.ZipFile(file, "w", zipfile.ZIP_STORED) as archive:
        for name in sorted(arrays):
            entry = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with archive.open(entry, "w") as member:
                np.lib.format.write_array(member, np.asarray(arrays[name]), allow_pickle=False)
