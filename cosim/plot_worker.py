"""A helper process that imports matplotlib while a run goes on, then draws its plot.

Importing matplotlib and loading its fonts takes about 0.8 s, more than the drawing
(about 0.4 s for the 2 m move). `maglev run` starts a `PlotWorker` before the run, so the
import happens on another core while the FMUs step; after the run only the drawing is
left, and it goes on while the run's own process writes the CSV.
The worker draws with `plot.plot_result`, the same function as in-process, so the
PNG is the same; where it cannot start, dies or fails, the caller draws in-process.

The worker ignores Ctrl-C (the run's own process decides what an interrupt means) and
ends on SIGTERM or when its input closes, removing what it had half written.

    python -m cosim.plot_worker     # one request, a JSON line on stdin; "ok" on stdout
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

#: how long the drawing may take before the caller gives up on the worker, s
DRAW_TIMEOUT = 120.0


class PlotWorker:
    """A started helper process (see the module docstring): `start` a drawing (or `plot`)
    once, `finish` it, then `close`."""

    def __init__(self) -> None:
        package_root = str(Path(__file__).resolve().parents[1])
        self.folder: tempfile.TemporaryDirectory | None = None  # the request's data and PNG
        try:
            self.process: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "cosim.plot_worker"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=package_root)
        except OSError:
            self.process = None

    def start(self, data: np.ndarray, names: list[str], units: list[str], variables: list,
              title: str) -> bool:
        """Have the plot of ``variables`` drawn while the caller goes on (`finish` takes
        it); False if the worker cannot (the caller then draws in-process)."""
        process = self.process
        if process is None or process.poll() is not None or self.folder is not None:
            return False
        self.folder = tempfile.TemporaryDirectory(prefix="maglev-plot-")
        folder = Path(self.folder.name)
        np.save(folder / "data.npy", data)
        request = {"data": str(folder / "data.npy"), "names": names, "units": units,
                   "variables": variables, "path": str(folder / "plot.png"), "title": title}
        try:
            if process.stdin is None:  # (never: it was started with a pipe)
                raise OSError("no pipe to the worker")
            process.stdin.write(json.dumps(request) + "\n")  # a line: it starts at once
            process.stdin.flush()
        except OSError:  # it has just ended
            self.close()
            return False
        return True

    def finish(self, path: Path) -> bool:
        """Wait for the drawing `start` began and put the PNG at ``path``; False if there
        is none (the caller then draws in-process). A Ctrl-C meanwhile ends the worker
        first."""
        process = self.process
        if process is None or self.folder is None:
            return False
        try:
            answer, _ = process.communicate(timeout=DRAW_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.close()
            return False
        except BaseException:  # Ctrl-C: nothing of the worker's may outlive the call
            self.close()
            raise
        drawn = Path(self.folder.name) / "plot.png"
        if process.returncode != 0 or answer.strip() != "ok" or not drawn.is_file():
            self.close()
            return False
        shutil.move(drawn, path)
        self.close()
        return True

    def plot(self, data: np.ndarray, names: list[str], units: list[str], variables: list,
             path: Path, title: str) -> bool:
        """Draw the plot of ``variables`` into ``path`` (`start`, then `finish`)."""
        return self.start(data, names, units, variables, title) and self.finish(path)

    def close(self) -> None:
        """End the worker (SIGTERM: it removes its half-written PNG), wait for it and
        remove the request's folder."""
        process = self.process
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self.folder is not None:
            self.folder.cleanup()


def _serve() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # run the `finally` clauses
    from .plot import plot_result, warm_up
    from .results import LoadedResult

    warm_up()
    line = sys.stdin.readline()
    if not line:  # the run ended without a plot
        return 0
    request: dict[str, Any] = json.loads(line)
    data = np.load(request["data"])
    names = request["names"]
    result = LoadedResult(names, dict(zip(names, request["units"])),
                          {name: data[:, i] for i, name in enumerate(names)}, {})
    plot_result(result, request["variables"], Path(request["path"]), title=request["title"])
    print("ok", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_serve())
