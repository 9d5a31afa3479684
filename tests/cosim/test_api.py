"""The Python API (`cosim.run`, `cosim.sweep`, ...): the README's example runs, results
come back with names, units and DataFrames, a failed run raises `RunFailed` with its rows,
errors speak the API's words, and `import cosim` stays light."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim
from tests.cosim.conftest import write_scenario
from tests.cosim.test_cli import FAILING, SHORT

ROOT = Path(__file__).resolve().parents[2]


def readme_example() -> str:
    """The first ```python block of the README's "Python API" section."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README: no python block in the Python API section"
    return match.group(1)


@pytest.mark.slow
def test_the_readme_example_runs(product_system, capsys) -> None:
    pytest.importorskip("pandas")
    exec(compile(readme_example(), "README.md (Python API)", "exec"), {})
    printed = capsys.readouterr().out
    assert printed.startswith("completed ['time', 'plant.d_meas[1]']\nz at the end: 1.")
    assert "\nA\n" in printed
    assert "override plant.body_mas: plant has no variable 'body_mas'" in printed


@pytest.mark.slow
def test_run_returns_names_units_columns_and_a_data_frame(product_system, tmp_path) -> None:
    pandas = pytest.importorskip("pandas")
    scenario = cosim.load_scenario(write_scenario(tmp_path, "short", SHORT))
    result = cosim.run(scenario, record=["plant.z", "plant.contact"], output_interval=0.01)
    assert result.completed and result.names == ["time", "plant.z", "plant.contact"]
    assert result.units["plant.z"] == "m" and len(result.column("time")) == 11
    frame = result.to_pandas()
    assert isinstance(frame, pandas.DataFrame) and frame.index.name == "time"
    assert np.array_equal(frame["plant.z"].to_numpy(), result["plant.z"])
    assert frame.attrs["units"]["plant.z"] == "m"
    assert result.metadata["descriptions"]["plant.z"]  # the model description's text
    with pytest.raises(KeyError, match="'plant.q' is not in the result"):
        result.column("plant.q")


@pytest.mark.slow
def test_a_run_an_fmu_stops_raises_run_failed_with_the_rows_so_far(product_system,
                                                                     tmp_path) -> None:
    path = write_scenario(tmp_path, "failing", FAILING)
    with pytest.raises(cosim.RunFailed, match=r"stopped at t=0.04 s \(discard\)") as caught:
        cosim.run(path)
    assert caught.value.result.status == "discard"
    assert len(caught.value.result["time"]) == 41
    returned = cosim.run(path, check=False)
    assert returned.status == "discard" and "off the platform" in returned.message
    assert np.array_equal(returned["plant.z"], caught.value.result["plant.z"])


@pytest.mark.slow
@pytest.mark.parametrize("arguments, error, match", [
    ({"parameters": {"plant.body_mas": 3}}, cosim.ConfigurationError,
     "override plant.body_mas: plant has no variable 'body_mas'"),
    ({"parameters": {"plant.body_mass": "heavy"}}, cosim.ConfigurationError,
     "'heavy' is not a valid Real value"),
    ({"step": 0.0007}, cosim.ConfigurationError, "does not divide the run"),
    ({"algorithm": "rk4"}, cosim.ConfigurationError, "algorithm must be one of"),
])
def test_bad_input_raises_in_the_apis_words(product_system, tmp_path, arguments, error,
                                            match) -> None:
    path = write_scenario(tmp_path, "short", SHORT)
    with pytest.raises(error, match=match) as caught:
        cosim.run(path, **arguments)
    assert "--" not in str(caught.value)  # no command-line option in an API error
    assert isinstance(caught.value, cosim.UsageError)


def test_unknown_scenarios_and_missing_fmus_are_usage_errors(tmp_path) -> None:
    with pytest.raises(cosim.ScenarioError, match="unknown scenario 'z-stp'"):
        cosim.run("z-stp")
    folder = tmp_path / "system"
    folder.mkdir()
    (folder / "SystemStructure.ssd").write_bytes(
        (ROOT / "cosim" / "system" / "SystemStructure.ssd").read_bytes())
    with pytest.raises(cosim.UsageError, match=r"no FMU at .*`make fmus` or `maglev build-fmus`"):
        cosim.run("z-step", system=folder)


def test_a_study_too_large_names_the_apis_max_runs() -> None:
    with pytest.raises(cosim.StudyError, match=r"\(max_runs\)"):
        cosim.load_study("payload", max_runs=3)
    with pytest.raises(cosim.UsageError, match="max_runs must be >= 1"):
        cosim.load_study("payload", max_runs=0)


def test_load_sweep_reads_the_table_as_a_data_frame(tmp_path) -> None:
    pytest.importorskip("pandas")
    (tmp_path / "runs.csv").write_text(
        "run_id,index,plant.body_mass,status,message,min_gap,wall_seconds\n"
        "a1,0,30.0,completed,,0.0025,1.5\nb2,1,40.0,discard,off the platform,,0.5\n")
    table = cosim.load_sweep(tmp_path)
    assert [r["run_id"] for r in table.failed] == ["b2"]
    frame = table.to_pandas()
    assert frame.loc["a1", "min_gap"] == 0.0025 and np.isnan(frame.loc["b2", "min_gap"])
    with pytest.raises(cosim.ResultFileError, match="no sweep table at"):
        cosim.load_sweep(tmp_path / "none")


@pytest.mark.slow
def test_import_cosim_loads_nothing_heavy() -> None:
    code = ("import sys, cosim; print(sorted(m for m in ('numpy', 'fmpy', 'matplotlib', "
            "'dask', 'scipy', 'numba', 'pandas') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, check=True)
    assert done.stdout.strip() == "[]"
    assert cosim.run.__module__ == "cosim.api" and "run" in dir(cosim)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        cosim.nothing  # noqa: B018


@pytest.mark.slow
def test_run_study_returns_the_table_and_the_series(product_system, tmp_path) -> None:
    pytest.importorskip("pandas")
    from tests.cosim.test_sweep import write_study
    path = write_study(tmp_path, "two", "[0.0, 20.0]", 0.2, models="[1]")
    table = cosim.run_study(path, tmp_path / "out", serial=True, keep_series=True)
    frame = table.to_pandas()
    assert len(frame) == 2 and set(frame["status"]) == {"completed"}
    assert list(frame["plant.payload_mass"]) == [0.0, 20.0]
    assert frame.index.name == "run_id" and not table.failed
    series = table.series(frame.index[1])
    assert series.units["plant.z"] == "m" and series["time"][-1] == pytest.approx(0.2)
    assert cosim.load_sweep(tmp_path / "out").rows == table.rows
