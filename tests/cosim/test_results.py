"""Results on disk and plots: round trip (CSV and .mat), the CSV as FMPy and pandas read it,
the partial flag, axis grouping."""
import json

from pathlib import Path

import numpy as np
import pytest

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
    assert first == '"time","plant.d[1]","plant.alpha","plant.x"'  # as fmpy writes it
    assert second == "0,0.003,0,0"  # numbers only: the units are in the sidecar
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


def test_fmpy_and_pandas_read_the_csv_as_floats(tmp_path) -> None:
    from fmpy.util import read_csv
    pandas = pytest.importorskip("pandas")
    path = write_result(result(), tmp_path, "run")["csv"]
    rows = read_csv(path)
    assert rows.dtype.names == ("time", "plant.d[1]", "plant.alpha", "plant.x")
    np.testing.assert_allclose(rows["plant.alpha"], np.sin(np.linspace(0, 1, 11)), rtol=1e-11)
    frame = pandas.read_csv(path)
    assert list(frame.columns) == list(rows.dtype.names)
    assert all(dtype == np.float64 for dtype in frame.dtypes)


def test_the_mat_file_round_trips_bit_for_bit_and_replaces_the_csv(tmp_path) -> None:
    from scipy.io import loadmat
    run = result()
    csv_paths = write_result(run, tmp_path, "run")
    paths = write_result(run, tmp_path, "run", data_format="mat")
    assert not csv_paths["csv"].exists()  # the files of a stem come from one run
    assert json.loads(paths["json"].read_text())["mat"] == "run.mat"
    for loaded in (load_result(paths["mat"]), load_result(paths["json"])):
        assert loaded.names == run.names and loaded.units["plant.alpha"] == "rad"
        for i, name in enumerate(run.names):
            assert np.array_equal(loaded[name], run.data[:, i])
    raw = loadmat(paths["mat"])  # as MATLAB sees it: one column vector per variable
    assert raw["plant_d_1_"].shape == (11, 1)
    assert [str(n[0]) for n in raw["names"].ravel()] == run.names


def test_matlab_names_are_valid_and_distinct() -> None:
    from cosim.results import matlab_names
    names = matlab_names(["time", "plant.d[1]", "plant_d_1_", "1x", "names", "a" * 70])
    assert names[:5] == ["time", "plant_d_1_", "plant_d_1__2", "x1x", "names_2"]
    assert len(names[5]) == 63


def test_a_csv_of_an_earlier_version_with_a_units_row_is_still_read(tmp_path) -> None:
    path = tmp_path / "old.csv"
    path.write_text("time,plant.x\ns,m\n0,1.5\n0.1,2.5\n")
    loaded = load_result(path)
    assert loaded.units == {"time": "s", "plant.x": "m"}
    assert loaded["plant.x"].tolist() == [1.5, 2.5]


@pytest.mark.parametrize("text, match", [
    ("", "no header row"), ('"time","x"\n0,1\n0.1,oops\n', "is not a result file"),
    ('"time","x"\n0,1,2\n', "3 columns but 2 names")])
def test_a_file_that_is_not_a_result_is_named(tmp_path, text, match) -> None:
    from cosim.results import ResultFileError
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ResultFileError, match=match):
        load_result(path)
    with pytest.raises(ResultFileError, match="no result at"):
        load_result(tmp_path / "none.mat")


def test_the_result_as_a_data_frame_keeps_time_units_and_status(tmp_path) -> None:
    pytest.importorskip("pandas")
    frame = load_result(write_result(result("discard"), tmp_path, "run")["json"]).to_pandas()
    assert frame.index.name == "time" and list(frame.columns) == ["plant.d[1]", "plant.alpha",
                                                                  "plant.x"]
    assert frame.attrs["units"]["plant.x"] == "m" and frame.attrs["status"] == "discard"
    assert frame["plant.x"].iloc[-1] == 2.0


def test_without_pandas_to_pandas_says_how_to_install_it(tmp_path, monkeypatch) -> None:
    import sys

    from cosim.errors import MissingDependency
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError
    loaded = load_result(write_result(result(), tmp_path, "run")["csv"])
    with pytest.raises(MissingDependency, match=r"to_pandas\(\) needs pandas.*pip install pandas"):
        loaded.to_pandas()


def test_units_scale_to_the_range_of_the_values_and_labels_name_the_quantity() -> None:
    from cosim.plot import axis_label, scaled_unit
    assert scaled_unit("m", [np.array([0.0, 1.98])]) == (1.0, "m")  # the 2 m move in m
    assert scaled_unit("m", [np.array([3e-3, 2.5e-3])]) == (1e3, "mm")  # gaps in mm
    assert scaled_unit("m", [np.array([2e-6, np.nan])]) == (1e6, "\u00b5m")
    assert scaled_unit("m/s", [np.array([1e-3])]) == (1.0, "m/s")  # no prefix for m/s
    assert axis_label(["plant.x", "controller.x_target"], "m", "m") == "x, x_target: length [m]"
    assert axis_label([f"plant.d[{i}]" for i in range(1, 5)], "m", "mm") == "d: length [mm]"
    assert axis_label(["plant.contact"], "", "", discrete=True) == "contact (state)"
    assert axis_label(["a.u", "a.v", "a.w", "a.y"], "kg", "kg") == "4 variables: mass [kg]"


def test_traces_on_one_axis_differ_and_booleans_are_steps(tmp_path, monkeypatch) -> None:
    import matplotlib.pyplot as plt
    t = np.linspace(0.0, 1.0, 101)
    same = 3e-3 + 0 * t
    contact = (t < 0.3).astype(float)
    loaded = load_result(write_result(RunResult(
        "completed", "", ["time", "plant.d[1]", "plant.d[2]", "plant.contact"],
        ["s", "m", "m", ""], np.column_stack([t, same, same, contact])), tmp_path, "r")["csv"])
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to look at it
    plot_result(loaded, ["plant.d[1]", "plant.d[2]", "plant.contact"], tmp_path / "p.png")
    gaps, state = figures[0].axes
    first, second = gaps.get_lines()
    assert first.get_linestyle() != second.get_linestyle()
    assert first.get_marker() != second.get_marker()
    assert first.get_markevery() != second.get_markevery()  # staggered: both visible
    assert gaps.get_ylabel() == "d: length [mm]" and first.get_ydata()[0] == pytest.approx(3.0)
    assert state.get_lines()[0].get_drawstyle() == "steps-post"
    assert first.get_drawstyle() == "default"
    assert [label.get_text() for label in state.get_yticklabels()] == ["false", "true"]
    plt.close("all")


def test_the_sweep_figure_labels_its_factor_axes_with_units(tmp_path, monkeypatch) -> None:
    import matplotlib.pyplot as plt

    from cosim.plot import plot_study
    from cosim.study import load_study
    study = load_study("payload")
    rows = [{"status": "completed", **run.factors, **{m.column: 1.0 for m in study.metrics}}
            for run in study.runs("digest")]
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    plot_study(study, rows, tmp_path / "s.png", {"plant.payload_mass": "kg",
                                                "plant.payload_x": "m"})
    panel = figures[0].axes[0]
    assert panel.get_xlabel() == "plant.payload_mass [kg]"
    assert panel.get_ylabel() == "plant.payload_x [m]"
    plt.close("all")
