"""Loop analysis through the co-simulation (`maglev margins`): a loop with a known answer
(two small FMUs of our own), the excitation master part, and the product's loops."""
from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from cosim.loop_analysis import analyse
from cosim.loops import load_loops
from cosim.scenario import load_scenario
from cosim.system import load_system
from tests.conftest import PYTHONFMU_LOADED

LOOP_FMUS = Path(__file__).with_name("loop_fmus")
BUILD = ("import sys; from pythonfmu.builder import FmuBuilder; "
         "FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2])")


@pytest.fixture(scope="module")
def known_loop(tmp_path_factory: pytest.TempPathFactory, pytestconfig: pytest.Config) -> Path:
    """The double-integrator plant and the PD controller built with pythonfmu, with their
    system file and loop file, in one folder (tests/conftest.py: the session then ends
    without Python's teardown)."""
    pytestconfig.stash[PYTHONFMU_LOADED] = True
    folder = tmp_path_factory.mktemp("known-loop") / "loop_fmus"
    (folder / "resources").mkdir(parents=True)
    for name in ("LoopPlant", "LoopPD"):  # in a fresh process: pythonfmu's own binaries,
        # whatever an earlier test imported
        subprocess.run([sys.executable, "-c", BUILD, str(LOOP_FMUS / f"{name}.py"),
                        str(folder / "resources")], check=True, capture_output=True)
    for name in ("SystemStructure.ssd", "loops.toml", "scenario.toml"):
        shutil.copy(LOOP_FMUS / name, folder / name)
    return folder


def exact_loop(kp: float, kd: float, gain: float, h: float, delay: int):  # -> control.TransferFunction
    """L(z) = C(z) P(z) z^-delay of the known loop: the ZOH double integrator
    gain h^2 (z + 1) / (2 (z - 1)^2) and the PD law kp + kd (1 - 1/z) / h."""
    import control

    z = control.tf([1, 0], [1], h)
    plant = gain * h * h * (z + 1) / (2 * (z - 1) ** 2)
    pd = kp + kd * (z - 1) / (z * h)
    return pd * plant * z ** -delay


@pytest.mark.parametrize("algorithm, delay", [("gauss-seidel", 0), ("jacobi", 1)])
def test_known_loop_margins_equal_python_controls_on_the_exact_discrete_loop(
        known_loop: Path, algorithm: str, delay: int) -> None:
    """Gauss-Seidel (the controller after the plant) closes the loop without delay, Jacobi
    adds one step; the measured margins must be those of the exact L(z) either way."""
    import control

    scenario = dataclasses.replace(load_scenario(known_loop / "scenario.toml"),
                                   algorithm=algorithm)
    analysis = analyse(scenario, loop_file=known_loop / "loops.toml",
                       system=load_system(known_loop))
    assert analysis.status == "completed"
    result, = analysis.loops
    measured = result.measured.margins
    exact = exact_loop(400.0, 30.0, 1.0, 0.001, delay)
    with warnings.catch_warnings():  # python-control checks its polynomial method on a grid
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, wpc, wgc = control.margin(exact)
    assert measured.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=0.5)
    assert measured.phase_margin_deg == pytest.approx(pm, abs=2.0)
    assert measured.crossover_hz == pytest.approx(wgc / (2 * np.pi), rel=0.01)
    assert measured.phase_crossovers_hz[0] == pytest.approx(wpc / (2 * np.pi), rel=0.01)
    assert result.predicted is None  # not our controller: nothing to set beside
    # noise-free: every line coherent, the plant's response the exact ZOH double integrator
    m = result.measured
    assert m.trusted.all()
    z = np.exp(2j * np.pi * m.frequency_hz * 0.001)
    zoh = 0.001 ** 2 * (z + 1) / (2 * (z - 1) ** 2)
    np.testing.assert_allclose(m.plant, zoh, rtol=1e-6)


def test_the_excitation_is_added_where_the_connection_reaches_the_plant(known_loop: Path
                                                                        ) -> None:
    """The plant gets c + d, the controller's recorded output stays c: the double
    integrator driven by passed + d from the recorded start gives the recorded y."""
    from cosim.excitation import Excitation, Multisine
    from cosim.master import simulate

    scenario = load_scenario(known_loop / "scenario.toml")
    signal = Multisine.log_spaced(0.2, (5.0, 200.0), 10, 0.5, 0.05, 0.001)
    excitation = Excitation(["plant.u"], [2.0], signal)
    result = simulate(load_system(known_loop), scenario, record=["pd.c", "plant.y", "plant.v"],
                      observers=[excitation])
    assert result.completed
    c, y, v = (result.column(n) for n in ("pd.c", "plant.y", "plant.v"))
    np.testing.assert_array_equal(excitation.passed[:-1, 0], c[:-1])  # what it passed
    assert np.isnan(excitation.passed[-1, 0])  # no step starts at the stop time
    assert np.abs(excitation.signal[:50]).max() == 0 and np.abs(excitation.signal).max() > 0.1
    u = c + 2.0 * excitation.signal  # (the last one never applied)
    y_model, v_model = np.zeros_like(y), np.zeros_like(v)
    for k in range(len(y) - 1):
        y_model[k + 1] = y_model[k] + v_model[k] * 0.001 + 0.5 * u[k] * 0.001 ** 2
        v_model[k + 1] = v_model[k] + u[k] * 0.001
    np.testing.assert_allclose(y, y_model, rtol=0, atol=1e-15)


def test_only_a_connected_input_can_be_excited(known_loop: Path) -> None:
    from cosim.excitation import Excitation, Multisine
    from cosim.master import simulate
    from cosim.wiring import ConfigurationError

    signal = Multisine.log_spaced(0.2, (5.0, 200.0), 10, 0.5, 0.05, 0.001)
    with pytest.raises(ConfigurationError, match=r"plant.gain is not a connected input"):
        simulate(load_system(known_loop), load_scenario(known_loop / "scenario.toml"),
                 observers=[Excitation(["plant.gain"], [1.0], signal)])


@pytest.mark.parametrize("change, message", [
    ({"into": [2.0]}, r"out_of . into = 2, it must be 1"),
    ({"into": [1.0, 1.0]}, r"into has 2 numbers, one per input \(1\)"),
    ({"amplitude": -1.0}, r"amplitude must be a positive number"),
    ({"colour": "red"}, r"unknown keys \['colour'\]"),
    ({"inputs": ["u"]}, r"inputs must be a list of 'component.variable' names"),
    ({"band": [0.5, float("nan")]}, r"band must be a list of finite numbers"),
])
def test_a_wrong_loop_declaration_is_named(tmp_path: Path, change: dict, message: str) -> None:
    import tomllib

    from cosim.loops import LoopFileError

    data = tomllib.loads((LOOP_FMUS / "loops.toml").read_text())
    data["loop"][0].update(change)
    lines = [f"periods = {data['periods']}", "[[loop]]"]
    lines += [f"{k} = {v!r}".replace("'", '"').replace("nan", "nan")
              for k, v in data["loop"][0].items()]
    (tmp_path / "loops.toml").write_text("\n".join(lines))
    with pytest.raises(LoopFileError, match=message):
        load_loops(tmp_path / "loops.toml")


@pytest.mark.parametrize("period, band, message", [
    (0.0025, (0.5, 100.0), r"period 0.0025 s must be a whole number"),
    (2.0, (0.1, 100.0), r"band 0.1-100 Hz must lie within 1/period = 0.5 Hz"),
    (2.0, (0.5, 600.0), r"and the Nyquist frequency 500 Hz"),
])
def test_an_excitation_the_time_base_cannot_carry_is_refused(period: float, band: tuple,
                                                             message: str) -> None:
    from cosim.excitation import Multisine
    from cosim.wiring import ConfigurationError

    with pytest.raises(ConfigurationError, match=message):
        Multisine.log_spaced(period, band, 40, 1.0, 0.0, 0.001)


def test_the_multisine_has_its_amplitudes_and_only_its_lines() -> None:
    from cosim.excitation import Multisine

    signal = Multisine.log_spaced(2.0, (0.5, 400.0), 40, 0.01, 0.0, 0.001, rise_above=20.0)
    period = signal.values(np.arange(2000) * 0.001)
    assert np.sqrt(np.mean(period ** 2)) == pytest.approx(signal.rms, rel=1e-9)
    spectrum = np.abs(np.fft.rfft(period)) * 2 / 2000
    lines = np.array(signal.lines)
    assert spectrum[np.setdiff1d(np.arange(len(spectrum)), lines)].max() < 1e-9 * spectrum.max()
    amplitude = spectrum[lines]
    assert amplitude[:10] == pytest.approx(0.01, rel=1e-9)  # below 20 Hz: as declared
    assert amplitude[-1] == pytest.approx(0.01 * 400.0 / 20.0, rel=1e-9)  # then it rises
    assert 80 < len(lines) < 125  # 40 a decade over 2.9 decades, fewer where harmonics are sparse


def test_maglev_margins_writes_its_table_and_figures_and_names_an_unknown_loop(
        known_loop: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import csv
    import json

    from cosim.cli import main
    from cosim.excitation import Multisine

    out = tmp_path / "out"
    assert main(["margins", str(known_loop / "scenario.toml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[1].startswith("position")  # the loop file beside the system
    with open(out / "margins.csv") as f:
        row, = csv.DictReader(f)
    assert float(row["measured_phase_margin_deg"]) == pytest.approx(66.0, abs=2.0)
    assert float(row["measured_upper_gain_margin_db"]) == pytest.approx(36.4, abs=0.5)
    assert row["predicted_phase_margin_deg"] == "nan" and row["linear"] == "yes"
    document = json.loads((out / "margins.json").read_text())  # strict JSON: no NaN
    assert document["status"] == "completed"
    assert document["details"]["position"]["predicted"] is None
    with open(out / "response.csv") as f:
        rows = list(csv.DictReader(f))
    lines = Multisine.log_spaced(2.0, (0.5, 450.0), 40, 1.0, 0.2, 0.001).frequencies
    np.testing.assert_allclose([float(r["frequency_hz"]) for r in rows], lines, rtol=1e-5)
    assert all(float(r["loop_coherence"]) > 0.999 for r in rows)
    for figure in ("bode.png", "nyquist.png", "plant.png"):
        assert (out / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["margins", str(known_loop / "scenario.toml"), "--loop", "speed",
                 "--out", str(tmp_path / "x")]) == 2
    assert "no loop 'speed' in" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def product_loops(product_system: Path):  # -> LoopAnalysis
    """The four levitation loops of the product at its operating point (hover), linear
    magnets, each measured at two amplitudes."""
    import cosim

    return cosim.measure_loops("hover", system=product_system, linearity=True)


def test_the_loop_file_excites_one_dof_each_as_the_controllers_transforms_do() -> None:
    from controller.design import J_lev_AB, J_lev_BA
    from controller.parameters import ControllerParameters

    p = ControllerParameters()
    loops = load_loops().loops
    for j, name in enumerate(("z", "alpha", "beta", "delta")):
        np.testing.assert_allclose(loops[name].out_of, J_lev_AB(p)[j], rtol=1e-12)
        np.testing.assert_allclose(loops[name].measured_weights, J_lev_AB(p)[j], rtol=1e-12)
        np.testing.assert_allclose(loops[name].into, J_lev_BA(p)[:, j], rtol=1e-12)


@pytest.mark.slow
def test_the_levitation_loops_have_the_design_models_margins(product_loops) -> None:
    """Measured through the co-simulation (the 7-DOF plant with torsion, eddy damping,
    sensor noise) against the DOF-wise design model (cosim.design): the plant's
    linearization at the operating point is the design model's, so the margins agree to
    what the noise leaves (README, "Loop analysis")."""
    assert product_loops.completed and [r.name for r in product_loops.loops] == [
        "z", "alpha", "beta", "delta"]
    for result in product_loops.loops:
        measured, predicted = result.measured.margins, result.predicted
        assert predicted is not None and not result.measured.checks, result.measured.checks
        assert measured.crossover_hz == pytest.approx(predicted.crossover_hz, rel=0.03)
        assert measured.phase_margin_deg == pytest.approx(predicted.phase_margin_deg, abs=1.5)
        assert measured.upper_gain_margin_db == pytest.approx(predicted.upper_gain_margin_db,
                                                              abs=0.5)
        if result.name != "delta":  # the open-loop unstable DOFs have a lower margin too
            assert measured.lower_gain_margin_db == pytest.approx(
                predicted.lower_gain_margin_db, abs=0.25)
            assert measured.lower_gain_margin_db < -2.0
        assert measured.modulus_margin == pytest.approx(predicted.modulus_margin, abs=0.02)
        # linear at this amplitude: half of it changes L by less than the noise
        assert result.linearity["max_db"] < 0.5 and result.linearity["max_deg"] < 3.0


@pytest.mark.slow
def test_the_plants_response_is_the_design_models_within_its_noise(product_loops) -> None:
    for result in product_loops.loops:
        deviation = result.deviation
        assert deviation["from_hz"] <= 0.5 and deviation["to_hz"] >= 140.0  # coherent band
        assert deviation["sigmas"] < 4.0  # every coherent line: what noise explains
        assert deviation["clear_to_hz"] >= 50.0  # where the noise is a tenth or less:
        assert deviation["clear_max_db"] < 0.75 and deviation["clear_max_deg"] < 4.5


KNOWN_LOOP_STUDY = """
description = "the known loop's margins over the proportional gain"
scenario = "scenario.toml"
loops = "loops.toml"
[factors]
"pd.kp" = [200.0, 800.0]
[metrics]
phase_margin = { metric = "loop_margin", loop = "position", quantity = "phase_margin_deg" }
upper_gain_margin = { metric = "loop_margin", loop = "position", quantity = "upper_gain_margin_db" }
"""


def test_a_study_of_loop_margins_excites_its_loop_in_every_run(known_loop: Path,
                                                             tmp_path: Path) -> None:
    """A study whose metrics are loop margins: one excited run per point, its table the
    exact loop's margins at each gain."""
    import control

    from cosim.api import run_study

    (known_loop / "kp.toml").write_text(KNOWN_LOOP_STUDY)
    table = run_study(known_loop / "kp.toml", tmp_path / "out", serial=True,
                      system=known_loop)
    assert [r["status"] for r in table.rows] == ["completed", "completed"]
    for row in table.rows:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            gm, pm, _, _ = control.margin(exact_loop(row["pd.kp"], 30.0, 1.0, 0.001, 0))
        assert row["phase_margin"] == pytest.approx(pm, abs=2.0)
        assert row["upper_gain_margin"] == pytest.approx(20 * np.log10(gm), abs=0.5)
    assert table.rows[0]["phase_margin"] > table.rows[1]["phase_margin"] + 10  # more gain


@pytest.mark.parametrize("text, message", [
    (KNOWN_LOOP_STUDY + 'gap = { metric = "min_gap" }\n',
     r"a study of loop margins takes only loop_margin metrics"),
    (KNOWN_LOOP_STUDY.replace('loop = "position", quantity = "phase_margin_deg"',
                              'loop = "speed", quantity = "phase_margin_deg"'),
     r"metric phase_margin: no loop 'speed' in .*loops.toml \(its loops: position\)"),
    (KNOWN_LOOP_STUDY.replace('"phase_margin_deg"', '"phase"'),
     r"metric phase_margin: quantity must be one of crossover_hz, phase_margin_deg"),
])
def test_a_wrong_study_of_loop_margins_is_refused_before_any_run(
        known_loop: Path, tmp_path: Path, text: str, message: str) -> None:
    from cosim.study import StudyError, load_study

    (known_loop / "bad.toml").write_text(text)
    with pytest.raises(StudyError, match=message):
        load_study(known_loop / "bad.toml")


@pytest.mark.parametrize("quantity, unit, worse", [
    ("phase_margin_deg", "deg", "lower"), ("predicted_crossover_hz", "Hz", "lower"),
    ("lower_gain_margin_db", "dB", "higher"), ("upper_gain_margin_db", "dB", "lower"),
    ("delay_margin_s", "s", "lower"), ("modulus_margin", "1", "lower")])
def test_a_loop_margins_unit_and_worse_side_follow_its_quantity(quantity: str, unit: str,
                                                               worse: str) -> None:
    """(a lower gain margin is negative: it is worse the nearer it comes to 0 dB)"""
    from cosim.metrics import METRICS

    metric = METRICS["loop_margin"]
    assert metric.unit_with({"quantity": quantity}) == unit
    assert metric.worse_with({"quantity": quantity}) == worse


def test_a_changed_loop_file_changes_the_run_ids_of_a_study(known_loop: Path) -> None:
    """(so that --resume never mixes rows of two excitations)"""
    from cosim.study import load_study

    (known_loop / "kp.toml").write_text(KNOWN_LOOP_STUDY)
    before = [r.run_id for r in load_study(known_loop / "kp.toml").runs("system")]
    original = (known_loop / "loops.toml").read_text()
    try:
        (known_loop / "loops.toml").write_text(original.replace("periods = 2", "periods = 3"))
        after = [r.run_id for r in load_study(known_loop / "kp.toml").runs("system")]
    finally:
        (known_loop / "loops.toml").write_text(original)
    assert len(set(before)) == 2 and not set(before) & set(after)


@pytest.mark.slow
def test_a_design_that_fails_leaves_the_measurement_and_says_why(product_system: Path,
                                                                  monkeypatch) -> None:
    import cosim.design
    from cosim.design import LoopDesignError

    def no_design(*args, **kwargs):
        raise LoopDesignError("the controller parameters give no design: test")
    monkeypatch.setattr(cosim.design, "design_loops", no_design)
    analysis = analyse(load_scenario("hover"), loops=["z"], system=load_system(product_system))
    row, = analysis.table()
    assert analysis.completed and row["measured_phase_margin_deg"] > 30
    assert math.isnan(row["predicted_phase_margin_deg"])
    assert row["design_note"] == "the controller parameters give no design: test"


def test_a_sampled_loop_is_measured_at_the_sample_time_its_run_sets() -> None:
    """The band limit of a sampled loop comes from the controller's Ts as the run sets it
    (`cosim.wiring.given_values`): its start value, then the scenario's, the parameter
    file's and an override, each later one winning."""
    from cosim.inputs import FileParameter
    from cosim.loops import _sample_time
    from cosim.system import PRODUCT_SYSTEM

    system, base = load_system(PRODUCT_SYSTEM), load_scenario("z-step")
    in_scenario = dataclasses.replace(base, parameters={"controller.Ts": 2e-3})
    in_file = dataclasses.replace(in_scenario, file_parameters=(
        FileParameter("controller.Ts", "Real", "5e-4", "set.ssv line 3", "s"),))
    assert _sample_time(system, base, {}, "controller.Ts") == 1e-3  # the FMU's start value
    assert _sample_time(system, in_scenario, {}, "controller.Ts") == 2e-3
    assert _sample_time(system, in_file, {}, "controller.Ts") == 5e-4
    assert _sample_time(system, in_file, {"controller.Ts": 2.5e-4}, "controller.Ts") == 2.5e-4
