"""Results on disk and plots: round trip, units header, partial flag, axis grouping."""
import json

from pathlib import Path

import numpy as np

from cosim.master import RunResult
from cosim.plot import plot_result
from cosim.results import load_result, write_result


def result(status: str = "completed") -> RunResult:
    t = np.linspace(0.0, 1.0, 11)
    data = np.column_stack([t, 3e-3 + 1e-4 * t, np.sin(t), 2.0 * t])
    return RunResult(status, "", ["time", "plant.d[1]", "plant.alpha", "plant.x"],
                     ["s", "m", "rad", "m"], data, {"step": 0.1})


def test_round_trip_keeps_names_units_values_and_metadata(tmp_path) -> None:
    paths = write_result(result("discard"), tmp_path, "run")
    first, second = paths["csv"].read_text().splitlines()[:2]
    assert first == "time,plant.d[1],plant.alpha,plant.x" and second == "s,m,rad,m"
    loaded = load_result(paths["json"])
    np.testing.assert_allclose(loaded["plant.alpha"], np.sin(np.linspace(0, 1, 11)), rtol=1e-11)
    assert loaded.units["plant.d[1]"] == "m"
    meta = json.loads(paths["json"].read_text())
    assert meta["partial"] and meta["step"] == 0.1 and meta["columns"]["plant.x"] == "m"
    assert not list(tmp_path.glob("*.part"))


def test_a_list_is_one_axis_and_plain_names_group_by_unit(tmp_path) -> None:
    import matplotlib.pyplot as plt
    loaded = load_result(write_result(result(), tmp_path, "run")["csv"])
    created = []
    original = plt.subplots

    def spy(*args, **kwargs):
        created.append(args[0])
        return original(*args, **kwargs)

    plt.subplots = spy
    try:
        plot_result(loaded, [["plant.x"], "plant.d[1]", "plant.alpha"], tmp_path / "a.png")
        plot_result(loaded, ["plant.x", "plant.d[1]", "plant.alpha"], tmp_path / "b.png")
    finally:
        plt.subplots = original
    assert created == [3, 2]  # x alone, then m and rad; or: one m axis, one rad axis
    assert (tmp_path / "a.png").stat().st_size > 10_000


def test_the_plot_worker_draws_the_same_png_and_leaves_nothing_when_ended(tmp_path) -> None:
    """`maglev run` has its plot drawn by a helper process that imported matplotlib during
    the run: the same bytes as drawn here. A worker that has ended draws nothing (the caller
    then draws in-process), and ending one leaves no files behind."""
    from cosim.plot_worker import PlotWorker
    from cosim.results import as_loaded

    run = result()
    variables = [["plant.x"], "plant.d[1]", "plant.alpha"]
    plot_result(as_loaded(run), variables, tmp_path / "here.png", title="t")
    worker = PlotWorker()
    try:
        assert worker.plot(run.data, run.names, run.units, variables, tmp_path / "there.png",
                           "t")
    finally:
        worker.close()
    assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    assert not worker.plot(run.data, run.names, run.units, variables, tmp_path / "x.png", "t")
    ended = PlotWorker()
    ended.close()
    assert ended.process.returncode != 0  # ended by SIGTERM, not done
    assert sorted(p.name for p in tmp_path.iterdir()) == ["here.png", "there.png"]


def test_the_plot_worker_draws_while_the_caller_goes_on_and_cleans_up(tmp_path) -> None:
    """`start` hands the drawing over and returns (the PNG appears only where `finish`
    puts it); a drawing started and not finished leaves nothing when the worker ends."""
    from cosim.plot_worker import PlotWorker
    from cosim.results import as_loaded

    run = result()
    variables = ["plant.d[1]"]
    plot_result(as_loaded(run), variables, tmp_path / "here.png", title="t")
    worker = PlotWorker()
    try:
        assert not worker.finish(tmp_path / "none.png")  # nothing started
        assert worker.start(run.data, run.names, run.units, variables, "t")
        assert not worker.start(run.data, run.names, run.units, variables, "t")  # once
        assert sorted(p.name for p in tmp_path.iterdir()) == ["here.png"]
        folder = Path(worker.folder.name)
        assert worker.finish(tmp_path / "there.png")
    finally:
        worker.close()
    assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    assert not folder.exists()
    abandoned = PlotWorker()
    assert abandoned.start(run.data, run.names, run.units, variables, "t")
    folder = Path(abandoned.folder.name)
    abandoned.close()
    assert not folder.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["here.png", "there.png"]
