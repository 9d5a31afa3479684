"""Bad input: detected, never a NaN command, a safe output and a reported fault."""
import math
import re

import numpy as np
import pytest

from controller import Controller, ControllerInputs, ControllerParameters
from verification.twin import run

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations


def sample(**changes) -> ControllerInputs:
    inputs = ControllerInputs(prop_on=False)
    for name, value in changes.items():
        setattr(inputs, name, value)
    return inputs


def all_finite(out) -> bool:
    return bool(np.isfinite(out.u_lev).all() and np.isfinite(out.u_prop).all()
                and np.isfinite(out.estimates).all() and math.isfinite(out.x_est))


@pytest.mark.parametrize("changes, message", [
    ({"d_meas": np.array([3e-3, math.nan, 3e-3, 3e-3])},
     r"d_meas\[2\] = nan m is not a valid gap"),
    ({"d_meas": np.array([3e-3, 3e-3, 3e-3, 0.5])}, r"d_meas\[4\] = 0.5 m is not a valid gap"),
    ({"i_meas": np.array([0.0, 0.0, math.inf, 0.0])}, r"i_meas\[3\] = inf A"),
    ({"x_meas": math.nan}, "x_meas = nan m is not a valid position"),
    ({"x_edge_age": -1e-3}, r"x_edge_age = -0.001 s is not a valid time since an edge"),
    ({"x_edge_age": math.nan}, r"x_edge_age = nan s"),
    ({"z_ref": math.nan}, "z_ref = nan is outside"),
    ({"delta_ref": 0.1}, "delta_ref = 0.1 is outside"),
    ({"x_ref": math.inf}, "x_ref = inf is not finite"),
])
def test_bad_inputs_raise_the_fault_flag_and_never_a_nan(changes: dict, message: str) -> None:
    controller = Controller()
    controller.step(sample())
    out = controller.step(sample(**changes))
    assert out.fault
    assert re.search(message, out.fault_message), out.fault_message
    assert all_finite(out)
    good = controller.step(sample())
    assert not good.fault and good.fault_message == ""


def test_a_short_dropout_is_bridged_and_a_long_one_lands() -> None:
    p = ControllerParameters()
    controller = Controller(p)
    normal = controller.step(sample()).u_lev
    broken = sample(d_meas=np.array([3e-3, math.nan, 3e-3, 3e-3]))
    for _ in range(p.fault_tolerance_samples):
        out = controller.step(broken)
        assert out.fault and "bridged" in out.fault_message
        np.testing.assert_allclose(out.u_lev, normal, atol=1e-6)  # at rest: same command
    out = controller.step(broken)
    assert "landing" in out.fault_message
    np.testing.assert_array_equal(out.u_lev, p.landing_voltage)
    out = controller.step(sample())  # sensor back: stays landed until lev_on is cycled
    assert out.fault and "landed" in out.fault_message
    np.testing.assert_array_equal(out.u_lev, p.landing_voltage)
    controller.step(sample(lev_on=False))
    out = controller.step(sample())
    assert not out.fault and np.abs(out.u_lev - p.landing_voltage).min() > 0.5


def test_persistent_sensor_fault_lands_the_vehicle_safely_in_closed_loop() -> None:
    """Gap sensor 2 dies at 0.3 s: the vehicle settles on its skids, not on the rail."""
    def sensor_dies(t: float, inputs: ControllerInputs) -> None:
        if t >= 0.3:
            inputs.d_meas[1] = math.nan

    r = run(1.0, lambda t: {"prop_on": False}, inject=sensor_dies)
    before, after = r["time"] < 0.3, r["time"] > 0.8
    assert not r["fault"][before].any() and r["fault"][after].all()
    gaps = np.stack([r[f"d[{i}]"] for i in range(1, 5)], axis=1)
    assert gaps[before].min() > 2.9e-3
    np.testing.assert_allclose(gaps[after], 6e-3, atol=1e-6)  # resting on the skids
    assert gaps.min() > 1e-3  # it never went for the rail
    assert all(np.isfinite(r[f"u_lev[{i}]"]).all() for i in range(1, 5))


def test_undo_returns_to_the_point_before_the_samples() -> None:
    """The FMU undoes a sample whose commands are not finite with `undo`: afterwards the
    controller continues exactly as if the samples since `undo_point` never happened."""
    def moving(k: int) -> ControllerInputs:
        return sample(prop_on=True, x_ref=0.3, x_meas=0.01 * (k // 20),
                      d_meas=np.full(4, 3e-3 + 1e-5 * math.sin(k)))

    controller, twin = Controller(), Controller()
    for k in range(50):
        controller.step(moving(k))
        twin.step(moving(k))
    point = controller.undo_point()
    for k in range(50, 60):
        controller.step(moving(k))
    assert not np.array_equal(controller.snapshot()["levitation.x_hat"],
                              twin.snapshot()["levitation.x_hat"])
    controller.undo(point)
    for k in range(50, 80):
        ours, theirs = controller.step(moving(k)), twin.step(moving(k))
        assert np.array_equal(ours.u_lev, theirs.u_lev) and np.array_equal(ours.u_prop,
                                                                            theirs.u_prop)
    assert controller.snapshot().tobytes() == twin.snapshot().tobytes()  # bit for bit


def test_a_state_with_an_unknown_mode_is_refused_before_anything_changes() -> None:
    """A state record is data a host hands in: a levitation mode that is no position in
    MODES raises, naming the field, and the controller is as it was."""
    controller = Controller()
    for k in range(30):
        controller.step(sample(x_meas=0.01 * k))
    before = controller.snapshot()
    record = before.copy()
    for name in ("references", "levitation.x_hat", "levitation.xi"):  # (before the mode)
        record[name] = record[name] + 1e-4
    record["levitation.mode"] = 7
    with pytest.raises(ValueError, match=r"levitation\.mode must be a position in"):
        controller.restore(record)
    assert controller.snapshot().tobytes() == before.tobytes()
