"""A helper process that imports matplotlib while a run goes on, then draws its plot.

Importing matplotlib and loading its fonts takes about 0.8 s, more than the drawing
(about 0.4 s for the 2 m move). `maglev run` starts a `PlotWorker` before the run, so the
import happens on another core while the FMUs step; after the run only the drawing is
left. The worker draws with `plot.plot_result`, the same function as in-process, so the
PNG is the same; where it cannot start, dies or fails, the caller draws in-process.

The worker ignores Ctrl-C (the run's own process decides what an interrupt means) and
ends on SIGTERM or when its input closes, removing what it had half written.

    python -m cosim.plot_worker     # one request, a JSON line on stdin; "ok" on stdout
"""
from __future__ import annotations

import json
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
    """A started helper process (see the module docstring); `plot` once, then `close`."""

    def __init__(self) -> None:
        package_root = str(Path(__file__).resolve().parents[1])
        try:
            self.process: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "cosim.plot_worker"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=package_root)
        except OSError:
            self.process = None

    def plot(self, data: np.ndarray, names: list[str], units: list[str], variables: list,
             path: Path, title: str) -> bool:
        """Draw the plot of ``variables`` into ``path``; False if the worker could not
        (the caller then draws in-process). A Ctrl-C meanwhile ends the worker first."""
        process = self.process
        if process is None or process.poll() is not None:
            return False
        with tempfile.TemporaryDirectory(prefix="maglev-plot-") as folder:
            array = Path(folder) / "data.npy"
            np.save(array, data)
            request = {"data": str(array), "names": names, "units": units,
                       "variables": variables, "path": str(Path(path).resolve()),
                       "title": title}
            try:
                answer, _ = process.communicate(json.dumps(request) + "\n",
                                                timeout=DRAW_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.close()
                return False
            except BaseException:  # Ctrl-C: nothing of the worker's may outlive the call
                self.close()
                raise
        return process.returncode == 0 and answer.strip() == "ok"

    def close(self) -> None:
        """End the worker (SIGTERM: it removes its half-written PNG) and wait for it."""
        process = self.process
        if process is None or process.poll() is not None:
            return
        process.terminate()
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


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
