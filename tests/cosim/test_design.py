"""Loop analysis (`cosim.design`, `maglev design`): K is the controller's law (the closed
loop of P and K has the eigenvalues of the controller's own closed-loop model, and K gives
the commands `levitation_sample` gives, sample by sample), the predicted margins are
python-control's of the exact discrete loop, a longer Ts and a Jacobi master cost phase,
the files round trip, bad input exits 2 with one line."""
from __future__ import annotations

import warnings

import control
import numpy as np
import pytest
import scipy.io

from controller import ControllerParameters, store
from controller.design import closed_loop_sampled
from controller.levitation import LevitationControl, levitation_sample
from cosim.cli import main
from cosim.design import (LoopDesignError, delay_line, design_loops, export, frequency_grid,
                          frequency_response)
from cosim.errors import UsageError
from tests.cosim.conftest import write_scenario

DOFS = ("z", "alpha", "beta", "delta")
CASES = [(delay, mode) for delay in (0, 1) for mode in ("gap", "zero_power")]


@pytest.fixture(scope="module")
def default_loops():
    return design_loops()


def assert_same_spectrum(got: np.ndarray, wanted: np.ndarray, tol: float = 1e-9) -> None:
    """Every wanted eigenvalue has its own got one within ``tol`` (multiset equality)."""
    got, wanted = list(np.asarray(got, dtype=complex)), np.asarray(wanted, dtype=complex)
    assert len(got) == len(wanted)
    for w in wanted:
        k = int(np.argmin([abs(g - w) for g in got]))
        assert abs(got[k] - w) < tol, (w, got)
        got.pop(k)


@pytest.mark.parametrize("delay, mode", CASES)
def test_closed_loop_of_plant_and_law_is_the_controllers_closed_loop(delay: int,
                                                                     mode: str) -> None:
    """control.feedback(P z^-delay, K) (u = c: positive feedback) has exactly the eigenvalues
    of `closed_loop_sampled` (plant, Kalman filter, law), plus z = 0 for the master's delay
    line, which holds a copy of the controller's own delay state u_prev."""
    p = ControllerParameters(delay_steps=delay)
    loops = design_loops(p, master_delay=delay, mode=mode)
    for d in getattr(store.get(p), mode):
        loop = loops[d.model.name]
        plant = loop.plant * delay_line(delay, p.Ts) if delay else loop.plant
        closed = control.feedback(plant, loop.controller, sign=1)
        wanted = np.linalg.eigvals(closed_loop_sampled(d, p))
        wanted = np.append(wanted, np.zeros(delay))
        assert_same_spectrum(np.linalg.eigvals(np.asarray(closed.A)), wanted)
        assert_same_spectrum(loop.poles, wanted)  # 1 + L = 0
        assert loop.spectral_radius == pytest.approx(np.abs(wanted).max(), rel=1e-12)
        assert loop.spectral_radius < 1.0
        assert loop.plant.dt == loop.controller.dt == loop.loop.dt == p.Ts
        assert loop.loop.nstates == loop.plant.nstates + loop.controller.nstates + delay


def law_commands(p: ControllerParameters, dof: int, y: np.ndarray, mode: str) -> np.ndarray:
    """The DOF commands jab @ u_local of `levitation_sample` fed the measurements y (N x 2:
    q, Theta of DOF ``dof``, the other DOFs at rest), from the zero state, reference 0."""
    law = LevitationControl(p, store.get(p))
    state = [np.zeros((4, 4)), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)]
    commands = []
    for q, theta in y:
        gaps = p.nominal_gap + law.jba[:, dof] * q
        currents = law.jba[:, dof] * theta / p.coil_turns
        new = [np.empty_like(s) for s in state]
        u_local = np.empty(4)
        levitation_sample(law.laws, *state, False, gaps, currents, np.zeros(4),
                          mode == "gap", *new, u_local)
        assert np.abs(u_local).max() < 0.5 * p.voltage_limit  # no saturation
        state = new
        commands.append(law.jab @ u_local)
    return np.array(commands)


@pytest.mark.parametrize("delay, mode", CASES)
def test_law_gives_the_commands_of_levitation_sample(delay: int, mode: str) -> None:
    p = ControllerParameters(delay_steps=delay)
    loops = design_loops(p, master_delay=delay, mode=mode)
    rng = np.random.default_rng(34 + delay)
    n = 300
    for j, dof in enumerate(DOFS):
        y = np.column_stack([rng.normal(0.0, 2e-6, n), rng.normal(0.0, 0.5, n)])  # m or rad, A
        wanted = law_commands(p, j, y, mode)
        got = control.forced_response(loops[dof].controller, T=np.arange(n) * p.Ts,
                                      U=y.T).outputs[0]
        scale = np.abs(wanted[:, j]).max()
        assert scale > 1e-3  # the commands are not trivially zero (V)
        np.testing.assert_allclose(got, wanted[:, j], rtol=0, atol=1e-9 * scale)
        others = np.delete(wanted, j, axis=1)
        assert np.abs(others).max() < 1e-9 * scale  # the DOFs decouple


def python_control_margins(loop) -> tuple:
    """(GM, PM, SM, w_180, w_c, w_s) of python-control's FRD method (its 'poly' method finds
    spurious crossings on these loops; 'best', what `control.margin` uses, falls back to
    FRD with a warning)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's badly conditioned coefficients
        return control.stability_margins(loop, returnall=True, method="frd")


@pytest.mark.parametrize("master_delay", [0, 1])
def test_predicted_margins_are_python_controls(master_delay: int) -> None:
    loops = design_loops(master_delay=master_delay)
    for dof in DOFS:
        m, loop = loops[dof].predicted, loops[dof].loop
        gm, pm, _, w_180, w_c, _ = python_control_margins(loop)
        # each gain margin at its phase crossover
        assert len(m.gain_margins_db) == len(gm) >= 2
        np.testing.assert_allclose(m.gain_margins_db, 20 * np.log10(gm), atol=0.1)
        np.testing.assert_allclose(m.phase_crossovers_hz, np.asarray(w_180) / (2 * np.pi),
                                   rtol=1e-3)
        # the phase margin of our crossover is python-control's at the same crossover
        k = int(np.argmin(np.abs(np.asarray(w_c) / (2 * np.pi) - m.crossover_hz)))
        assert m.crossover_hz == pytest.approx(w_c[k] / (2 * np.pi), rel=1e-3)
        assert m.phase_margin_deg == pytest.approx(pm[k], abs=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, _ = control.margin(loops["z"].loop)
    z = loops["z"].predicted
    assert z.gain_margins_db[0] < 0 < z.gain_margins_db[1]  # open-loop unstable: lower GM
    assert z.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=0.1)  # margin(): lower
    assert z.phase_margin_deg == pytest.approx(pm, abs=0.5)


def test_response_is_the_loop_and_plant_response_the_design_model(default_loops) -> None:
    z = default_loops["z"]
    f = np.array([0.3, 3.0, 30.0, 300.0])
    at = np.exp(2j * np.pi * f * z.ts)
    np.testing.assert_allclose(z.response(f), [z.loop(v) for v in at], rtol=1e-9)
    np.testing.assert_allclose(z.response(f), -np.array([(z.controller(v) @ z.plant(v))[0, 0]
                                                         for v in at]), rtol=1e-9)
    # the ZOH model approaches the continuous DOF model well below the Nyquist frequency
    model = store.get(ControllerParameters()).gap[0].model
    f_low = np.array([0.2, 1.0, 5.0])
    continuous = [np.linalg.solve(2j * np.pi * v * np.eye(3) - model.a, model.b)[0, 0]
                  for v in f_low]
    np.testing.assert_allclose(z.plant_response(f_low), continuous, rtol=0.02)
    # the magnets' negative stiffness: z is open-loop unstable, its ZOH poles exp(s Ts)
    poles = np.linalg.eigvals(np.asarray(z.plant.A))
    assert_same_spectrum(poles, np.exp(np.linalg.eigvals(model.a) * z.ts))
    assert np.abs(poles).max() > 1.0


def test_longer_sample_time_costs_phase_margin_and_a_jacobi_master_one_sample() -> None:
    """More delay in the loop: a longer Ts (redesigned for it) has a smaller phase margin
    for z; a Jacobi master's extra sample keeps |L|, so the crossover, and takes exactly
    Ts off the delay margin."""
    pms = [design_loops({"Ts": ts})["z"].predicted.phase_margin_deg for ts in (2.5e-4, 1e-3, 3e-3)]
    assert pms[0] > pms[1] + 0.1 and pms[1] > pms[2] + 0.5
    for ts in (5e-4, 1e-3):
        seidel, jacobi = (design_loops({"controller.Ts": ts}, master_delay=k)["z"].predicted
                          for k in (0, 1))
        assert jacobi.crossover_hz == pytest.approx(seidel.crossover_hz, rel=1e-9)
        assert jacobi.delay_margin_s == pytest.approx(seidel.delay_margin_s - ts, abs=1e-6)
        assert jacobi.gain_margins_db[-1] < seidel.gain_margins_db[-1] - 1.0


def rebuilt(data, dof: str, part: str, ts: float):
    return control.ss(*(np.atleast_2d(data[f"{dof}_{part}_{m}"]) for m in "ABCD"), ts)


@pytest.mark.parametrize("suffix", [".npz", ".mat"])
def test_maglev_design_writes_a_file_that_round_trips(default_loops, tmp_path, capsys,
                                                      suffix: str) -> None:
    out = tmp_path / "sub" / f"loops{suffix}"
    assert main(["design", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Ts = 1 ms, gap mode, delay_steps = 0, master delay 0" in printed
    assert f"loops   {out}" in printed
    z = default_loops["z"].predicted
    assert f"{z.crossover_hz:.2f}" in printed and f"{z.phase_margin_deg:.1f}" in printed
    data = (dict(np.load(out)) if suffix == ".npz"
            else scipy.io.loadmat(str(out), squeeze_me=False, chars_as_strings=True))
    ts = float(np.squeeze(data["Ts"]))
    assert ts == 1e-3 and int(np.squeeze(data["master_delay"])) == 0
    assert "L = -K P" in str(np.squeeze(data["description"]))
    f = frequency_grid(ts)[::50]
    for dof, loop in default_loops.items():
        for part in ("plant", "controller", "loop"):
            system = rebuilt(data, dof, part, ts)
            for i in range(system.noutputs):
                for k in range(system.ninputs):
                    np.testing.assert_allclose(
                        frequency_response(system, f, i, k),
                        frequency_response(getattr(loop, part), f, i, k), rtol=1e-12)
        np.testing.assert_allclose(np.ravel(data[f"{dof}_M"]), np.ravel(loop.estimator_gain))
        np.testing.assert_allclose(np.ravel(data[f"{dof}_K_x"]), loop.gains["K_x"])
        m = loop.predicted
        assert float(np.squeeze(data[f"{dof}_phase_margin_deg"])) == m.phase_margin_deg
        np.testing.assert_array_equal(np.ravel(data[f"{dof}_gain_margins_db"]),
                                      m.gain_margins_db)
        for key in ("crossover_hz", "delay_margin_s", "modulus_margin"):
            assert float(np.squeeze(data[f"{dof}_{key}"])) == getattr(m, key)


def test_export_writes_the_path_given_whatever_the_case_of_its_suffix(default_loops,
                                                                     tmp_path) -> None:
    """numpy and scipy append their suffix to a name without it (".NPZ" is not ".npz"):
    the file is written through a handle, then renamed."""
    for name in ("loops.NPZ", "loops.Mat"):
        assert export(default_loops, tmp_path / name) == tmp_path / name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loops.Mat", "loops.NPZ"]
    assert np.load(tmp_path / "loops.NPZ")["z_M"].shape == (4, 2)
    assert scipy.io.loadmat(str(tmp_path / "loops.Mat"))["z_M"].shape == (4, 2)


def test_a_scenario_gives_its_controller_parameters_and_algorithm(tmp_path, capsys) -> None:
    scenario = write_scenario(tmp_path, "fast-jacobi", """
description = "half a millisecond on a Jacobi master"
stop_time = 0.1
step = 0.0005
algorithm = "jacobi"
[parameters]
"controller.Ts" = 0.0005
"controller.prop_on" = false
"plant.magnet_model" = 1
""")
    assert main(["design", str(scenario)]) == 0
    printed = capsys.readouterr().out
    assert "Ts = 0.5 ms" in printed and "master delay 1 sample(s) (jacobi)" in printed
    wanted = design_loops({"Ts": 5e-4}, master_delay=1)["z"].predicted
    assert f"{wanted.phase_margin_deg:7.1f}" in printed
    argv = ["design", str(scenario), "--algorithm", "gauss-seidel", "--param",
            "controller.Ts=0.001"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "Ts = 1 ms" in printed and "master delay 0 sample(s) (gauss-seidel)" in printed


@pytest.mark.parametrize("argv, named", [
    (["--param", "controller.Ts=abc"], "controller.Ts: 'abc' is not a valid Real value"),
    (["--param", "controller.Ts=0"], "controller.Ts must be > 0"),
    (["--param", "controller.Tss=0.001"], "no parameter 'Tss' (did you mean 'controller.Ts'"),
    (["--param", "plant.mass=50"], "plant.mass: not a controller parameter"),
    (["--param", "controller.zero_power=1"], "controller.zero_power: an input"),
    (["--param", "controller.delay_steps=0.5"], "delay_steps: '0.5' is not a valid Integer"),
    (["--out", "loops.csv"], "must end in .npz (numpy) or .mat"),
    (["no-such-scenario"], "unknown scenario 'no-such-scenario'"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(argv, named, tmp_path, capsys,
                                                            monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["design", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert named in captured.err
    assert list(tmp_path.iterdir()) == []


def test_api_errors_are_usage_errors_naming_the_value(default_loops, tmp_path) -> None:
    for values, named in (({"Tss": 1e-3}, "'Tss'"), ({"controller.Ts": "abc"}, "Ts"),
                          ({"fast_zeta": 1.5}, "fast_zeta")):
        with pytest.raises(LoopDesignError, match=named):
            design_loops(values)
    assert issubclass(LoopDesignError, UsageError)
    for delay in (-1, True, 0.5):
        with pytest.raises(LoopDesignError, match="master_delay"):
            design_loops(master_delay=delay)
    with pytest.raises(LoopDesignError, match="mode"):
        design_loops(mode="float")
    with pytest.raises(LoopDesignError, match="txt"):
        export(default_loops, tmp_path / "loops.txt")
    assert list(tmp_path.iterdir()) == []
    import cosim  # the lazy API
    assert cosim.design_loops is design_loops
    # a record, a mapping of the same values and the defaults agree
    same = design_loops(ControllerParameters(Ts=1e-3))["z"].predicted
    assert design_loops({"controller.Ts": "0.001"})["z"].predicted == same
    assert default_loops["z"].predicted == same
