"""Both FMUs under a hostile host: refused state blobs, calls out of order, amplifiers
driven to absurd commands. (The full value matrix is tests/fuzz.)"""
from __future__ import annotations

import math

import pytest

from tests.fmus.conftest import drive

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

H = 1e-3


@pytest.fixture(params=["plant", "controller"])
def fmus(request, plant_fmu, controller_fmu) -> tuple:
    """(the FMU under test, the other one, a recorded output, a parameter, an input)"""
    if request.param == "plant":
        return plant_fmu, controller_fmu, "z", {"body_mass": 60.0}, {"u_lev[1]": 0.5}
    return controller_fmu, plant_fmu, "u_lev[1]", {"mass": 90.0}, {"z_ref": 1e-4}


def test_tampered_truncated_or_foreign_states_are_refused(fmus, tmp_path) -> None:
    fmu, other, output, _, _ = fmus
    result = drive("tamper", {"fmu": fmu, "foreign": str(other), "n_flips": 200, "record": [output],
                              "steps": [{"h": H}] * 40}, tmp_path)
    assert result["cases"] == 205
    assert result["accepted"] == []
    assert result["after"] == result["again"]  # the refusals left the instance as it was


def test_calls_out_of_order_are_errors_that_change_nothing(fmus, tmp_path) -> None:
    fmu, _, output, parameter, inputs = fmus
    result = drive("misuse", {"fmu": fmu, "record": [output], "parameter": parameter,
                              "input": inputs, "steps": [{"h": H}] * 3}, tmp_path)
    assert result["statuses"] == {
        "repeated communication point": "error", "skipped ahead to 5 s": "error",
        "parameter after initialization": "error", "next step on time": "ok",
        "doStep after terminate": "error", "setReal after terminate": "error",
        "getReal after terminate": "ok"}  # FMI 2.0: final values are readable
    assert any("not the end of the previous step" in line for line in result["log"])
    assert any("fixed parameter" in line for line in result["log"])


@pytest.mark.parametrize("magnet_model", [0, 1])  # linear, nonlinear
def test_absurd_coil_commands_hit_the_stops_not_infinity(plant_fmu, tmp_path,
                                                         magnet_model: int) -> None:
    """+-1e6 V, alternating every 0.1 s for 2 s (a controller with a sign error): the
    converters saturate at their command limit, the magnets stop at the rail and the
    skids stop the fall; every output stays finite, inside the reachable set."""
    steps = [{"h": H, "inputs": {f"u_lev[{i}]": (1e6 if (k // 100) % 2 == 0 else -1e6)
                                 for i in range(1, 5)}} for k in range(2000)]
    record = ["d[1]", "d[3]", "z", "alpha", "beta", "delta", "v_z", "F_mag[1]", "i_meas[1]",
              "P_total", "contact"]
    result = drive("replay", {"fmu": plant_fmu, "parameters": {"magnet_model": magnet_model},
                              "record": record, "steps": steps}, tmp_path)
    rows = [dict(zip(record, row)) for row in result["rows"]]
    assert len(rows) == 2000
    for row in rows:
        assert all(math.isfinite(v) for k, v in row.items() if k != "contact"), row
        assert 0.0 <= row["d[1]"] <= 6e-3 and 0.0 <= row["d[3]"] <= 6e-3
        # z = 3 mm is the rail, the skids are 3 mm below the operating point; the glide
        # pads yield under the saturated pull (F/k = 7.9 kN / 5e7 N/m = 0.16 mm static,
        # about twice that on impact)
        assert -3.5e-3 <= row["z"] <= 3.5e-3, row
        assert abs(row["v_z"]) < 5.0 and abs(row["i_meas[1]"]) <= 10.0 + 1e-9
    at_rail = [r["contact"] for r in rows if r["d[1]"] == 0.0]
    on_skids = [r["contact"] for r in rows if r["d[1]"] == 6e-3]
    assert at_rail and on_skids and all(at_rail) and all(on_skids)


def test_time_accumulated_in_floating_point_and_a_remainder_step(plant_fmu, controller_fmu,
                                                                 tmp_path) -> None:
    """A master that adds t += h (as OMSimulator and fmusim do) and ends with a 1e-13 s
    remainder step: no discard, and the same z as with t = k h."""
    n = 10_000  # 10 s at 1 ms
    common = {"fmu": plant_fmu, "plant": str(plant_fmu), "controller": str(controller_fmu),
              "h": H, "steps": n,
              "plant_to_controller": [f"{s}[{i}]" for s in ("d_meas", "i_meas")
                                      for i in range(1, 5)] + ["x_meas", "x_edge_age"],
              "controller_to_plant": [f"{s}[{i}]" for s in ("u_lev", "u_prop", "comm")
                                      for i in range(1, 5)]}
    exact = drive("float_time", {**common, "accumulate": False}, tmp_path)
    accumulated = drive("float_time", {**common, "accumulate": True, "remainder": 1.0946799e-13},
                        tmp_path)
    assert accumulated["t_end"] != n * H  # the round-off is really there
    assert len(accumulated["z"]) == n + 1
    assert max(abs(a - b) for a, b in zip(accumulated["z"], exact["z"])) <= 1e-12
    assert abs(accumulated["z"][-1] - accumulated["z"][-2]) <= 1e-12


@pytest.mark.parametrize("which", ["plant", "controller"])
def test_initial_unknowns_declare_what_initialization_really_depends_on(
        which: str, plant_fmu, controller_fmu, tmp_path) -> None:
    """Change each input alone in initialization mode: only outputs that declare it in
    their InitialUnknowns dependencies change (the plant's depend on the payload only, so
    the system's connections form no loop at initialization)."""
    from fmpy import read_model_description

    fmu = plant_fmu if which == "plant" else controller_fmu
    md = read_model_description(str(fmu))
    declared = {u.variable.name: {d.name for d in u.dependencies} for u in md.initialUnknowns}
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    changes = {v.name: (not v.start if v.type == "Boolean" else
                        (int(v.start) + 1) % 6 if v.type == "Integer" else
                        float(v.start) + (1e-4 if v.unit in ("m", "rad") else 1.0))
               for v in inputs}
    base = {"payload_mass": 5.0} if which == "plant" else {}
    result = drive("initial_dependencies", {"fmu": fmu, "changes": changes, "base": base},
                   tmp_path)
    for name, outputs in result["changed"].items():
        for output in outputs:
            assert name in declared[output], f"{output} changes with {name} at initialization"
    if which == "plant":
        assert result["changed"]["payload_mass"] and not result["changed"]["u_lev[1]"]
        assert all(d.causality == "parameter" or d.name.startswith("payload_")
                   for u in md.initialUnknowns for d in u.dependencies)
    else:
        assert result["changed"]["d_meas[1]"]


def test_a_missing_python_package_is_named_with_the_command_to_install_it(plant_fmu,
                                                                        tmp_path) -> None:
    """A host Python without scipy: instantiation fails cleanly (the host goes on) and the
    error log names the package and how to install the FMU's requirements."""
    import subprocess
    import sys

    (tmp_path / "sitecustomize.py").write_text("import sys\nsys.modules['scipy'] = None\n")
    code = f"""
from cosim.fmu import Component, FmuError
c = Component({str(plant_fmu)!r}, "p")
try:
    c.instantiate()
    print("instantiated")
except FmuError:
    print("refused")
print("\\n".join(c.log))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    lines = done.stdout.splitlines()
    assert done.returncode == 0 and lines[0] == "refused", done.stdout + done.stderr[-2000:]
    assert any(line.startswith("[error]") and "'scipy'" in line and "pip install -r" in line
               and "requirements.txt" in line for line in lines[1:]), lines


SERVED = {  # (FMU, input, good value, bad values, a second input, its good/bad, output)
    "plant Real": ("plant", "payload_mass", 20.0, {"nan": math.nan, "inf": math.inf,
                                                   "1e300": 1e300, "-1": -1.0},
                   "u_lev[2]", 0.3, math.nan, "z"),
    "plant Integer": ("plant", "comm[1]", 2, {"6": 6, "-1": -1}, "comm[2]", 1, 7, "z"),
    "controller Real": ("controller", "x_edge_age", 0.01, {"nan": math.nan, "-1": -1.0},
                        "x_ref", 0.5, math.inf, "u_lev[1]"),
}


@pytest.mark.parametrize("case", SERVED)
def test_values_served_by_the_binary_are_checked_like_any_other(case, plant_fmu,
                                                                 controller_fmu, tmp_path) -> None:
    """In stepping mode the binary answers gets and sets of inputs and outputs without a
    Python call (fmus/README.md). A value the Python side would refuse still gets
    fmi2Error with its message and changes nothing, also as the bad second value of a
    pair; a state taken after such a set holds it; a doStep takes what the binary was given
    (also after a refused doStep, and a state after the step holds it); an fmi2Boolean 2
    reads back true."""
    which, name, good, bad, other, other_good, other_bad, output = SERVED[case]
    spec = {"fmu": plant_fmu if which == "plant" else controller_fmu, "input": name,
            "good": good, "bad": bad, "other": other, "other_good": other_good,
            "other_bad": other_bad, "output": output}
    if which == "controller":
        spec["boolean"] = "lev_on"
    answers = drive("served", spec, tmp_path)["answers"]
    assert answers.pop("good") == "ok" and answers.pop("good: value after") == good
    assert answers.pop("good: answered by Python") == []  # served by the binary
    setter = "set_integer" if case == "plant Integer" else "set_real"
    for label in [*bad, "pair with a bad second value"]:
        assert answers.pop(label) == "error", label
        assert answers.pop(f"{label}: answered by Python") == [setter], label  # its message
        assert answers.pop(f"{label}: value after") == good, label
    assert answers.pop("after set_state") == good
    assert answers.pop("step of nan s") == "error"
    assert answers.pop("served set after a refused step") == other_good
    assert answers.pop("served set in the state after a step") == other_good
    assert answers.pop("output after terminate equals before") is True
    if which == "controller":
        assert answers.pop("boolean set to 2") is True
    assert answers == {}
