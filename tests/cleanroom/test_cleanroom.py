"""The FMUs as a colleague meets them (`make cleanroom`, in CI; not in `make test`).

On the oldest and the newest Python of this machine (3.10 to 3.13): the project installed
with pip (not editable) into a new virtual environment builds the FMUs with `maglev
build-fmus`; a second new environment holds only what the FMUs' requirements.txt lists,
and fmpy. There, with HOME and XDG_CACHE_HOME an empty read-only folder and the FMUs
unpacked into a read-only folder (for root, read-only mounts in a mount namespace of its
own: root may write into any folder), a plain fmpy loop over the 2 m move equals our
master's run bit for bit, imports no numba and writes nothing under HOME.

And two builds of the same code with the same Python, from two places (the checkout's
`make fmus` in its editable environment, and a copy of the tree installed into a new
environment), are the same bytes, entry by entry, but the one file that only hints where
Python is (resources/python.txt).
"""
from __future__ import annotations

import concurrent.futures
import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.cleanroom]

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
HINT = "resources/python.txt"


def interpreters() -> dict[str, Path]:
    """The oldest and the newest CPython 3.10 to 3.13 of this machine (pyenv's, and the
    one running), by version: {"3.10": path, ...}."""
    found = {f"{sys.version_info.major}.{sys.version_info.minor}": Path(sys.executable)}
    pyenv = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv")) / "versions"
    for python in sorted(pyenv.glob("3.1[0-3].*/bin/python3")):
        found.setdefault(re.match(r"3\.1\d", python.parent.parent.name).group(0), python)
    versions = sorted(found, key=lambda v: tuple(map(int, v.split("."))))
    return {v: found[v] for v in {versions[0], versions[-1]}}


def run(command: list, **kwargs) -> subprocess.CompletedProcess:
    done = subprocess.run([str(c) for c in command], capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, command))} exited {done.returncode}:\n"
                             f"{done.stdout[-2000:]}\n{done.stderr[-4000:]}")
    return done


def tree_copy(target: Path) -> Path:
    """The project's files (tracked and not ignored, as in the working tree): a clone."""
    listed = run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                 cwd=ROOT).stdout.split("\0")
    for name in filter(None, listed):
        if (ROOT / name).is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, target / name)
    return target


def venv(python: Path, folder: Path, *install: str) -> Path:
    """A new virtual environment of ``python`` with ``install`` (pip arguments)."""
    run([python, "-m", "venv", folder])
    run([folder / "bin" / "python", "-m", "pip", "install", "--quiet", *install], timeout=1800)
    return folder / "bin" / "python"


def built(python: Path, room: Path) -> Path:
    """The project installed into a new environment of ``python`` and its FMUs built
    there (`maglev build-fmus`): their folder."""
    source = tree_copy(room / "clone")
    builder = venv(python, room / "build-env", str(source))
    out = room / "fmus"
    run([builder.parent / "maglev", "build-fmus", "--out", out], timeout=1800, cwd=room)
    return out


@pytest.fixture(scope="module")
def rooms() -> dict[str, Path]:
    """A room per interpreter (and "same" for the checkout's Python), each with its FMUs
    built, two at a time."""
    base = Path(tempfile.mkdtemp(prefix="maglev-cleanroom-"))
    pythons = {**interpreters(), "same": Path(sys.executable)}
    try:
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            futures = {key: pool.submit(built, python, base / key.replace(".", ""))
                       for key, python in pythons.items()}
            yield {key: future.result().parent for key, future in futures.items()}
    finally:
        shutil.rmtree(base, ignore_errors=True)


def read_only(command: list, *folders: Path) -> list:
    """``command`` with ``folders`` read-only: their modes, and for root (whom modes do
    not stop) read-only bind mounts in a mount namespace of the command's own."""
    for folder in folders:
        for p in [folder, *folder.rglob("*")]:
            p.chmod(stat.S_IMODE(p.stat().st_mode) & ~0o222)
    if os.geteuid() != 0:
        return command
    mounts = " && ".join(f"mount --bind {shlex.quote(str(f))} {shlex.quote(str(f))} && "
                         f"mount -o remount,bind,ro {shlex.quote(str(f))}" for f in folders)
    return ["unshare", "-m", "sh", "-c", f'{mounts} && exec "$@"', "sh", *command]


@pytest.mark.parametrize("version", sorted(interpreters()))
def test_the_fmus_run_where_only_their_requirements_are_equal_to_the_master_bit_for_bit(
        rooms, version) -> None:
    room = rooms[version]
    python, fmus = Path(interpreters()[version]), room / "fmus"
    builder = room / "build-env" / "bin" / "python"
    run([builder, HERE / "plan.py", fmus / "MaglevConveyor.ssp", room], cwd=room, timeout=600)
    cli = room / "cli"
    run([builder.parent / "maglev", "run", "feed-2m", "--system", fmus / "MaglevConveyor.ssp",
         "--no-plot", "--quiet", "--out", cli], cwd=room, timeout=600)

    requirements = sorted({line for fmu in ("MaglevPlant", "MaglevController")
                           for line in zipfile.ZipFile(fmus / f"{fmu}.fmu").read(
                               "resources/requirements.txt").decode().split()})
    runner = venv(python, room / "run-env", *requirements, "fmpy")
    unpacked, home = room / "unpacked", room / "home"
    for fmu in ("MaglevPlant", "MaglevController"):
        with zipfile.ZipFile(fmus / f"{fmu}.fmu") as archive:
            archive.extractall(unpacked / fmu)
    home.mkdir()
    loop = room / "loop"
    loop.mkdir()
    env = {"PATH": "/usr/bin:/bin", "HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache"),
           "TMPDIR": str(loop)}
    command = [runner, HERE / "fmpy_loop.py", room / "plan.json", unpacked, loop / "rows.npy"]
    done = run(command, env=env, cwd=loop, timeout=600)  # a home that could be written
    assert list(home.rglob("*")) == [], "something was written under HOME"
    assert [p.name for p in loop.iterdir()] == ["rows.npy"]
    done = run(read_only(command, unpacked, home), env=env, cwd=loop, timeout=600)
    assert json.loads(done.stdout.splitlines()[-1]) == {"numba": False, "rows": 8001}
    assert "plain Python" not in done.stdout  # the native steps loaded, from there
    taken = [int(n) for n in re.findall(r"(\d+) of 8000 doSteps were taken", done.stdout)]
    assert len(taken) == 2 and min(taken) > 7000, taken
    ours, theirs = np.load(room / "master.npy"), np.load(loop / "rows.npy")
    assert ours.shape == theirs.shape == (8001, len(json.loads(
        (room / "plan.json").read_text())["names"]))
    assert np.array_equal(ours, theirs)  # bit for bit (no NaN in either)
    csv = (cli / "feed-2m.csv").read_text().splitlines()
    assert len(csv) == 8001 + 1  # names, rows (the units are in the JSON sidecar)
    x = ours[:, 1 + json.loads((room / "plan.json").read_text())["names"][1:].index("plant.x")]
    assert x[-1] > 1.9  # the move was made (to the rest position nearest 2 m)


def test_two_builds_from_two_places_with_the_same_python_are_the_same_bytes(rooms) -> None:
    """The checkout's `make fmus` (editable environment) and a copy of the tree installed
    into a new environment of the same Python."""
    names = ["MaglevPlant.fmu", "MaglevController.fmu"]
    for name in names:
        with zipfile.ZipFile(ROOT / "fmus" / name) as a, \
                zipfile.ZipFile(rooms["same"] / "fmus" / name) as b:
            assert a.namelist() == b.namelist(), name
            differing = [n for n in a.namelist() if a.read(n) != b.read(n)]
            assert differing == [HINT], (name, differing)
            assert [i.date_time for i in a.infolist()] == [i.date_time for i in b.infolist()]
