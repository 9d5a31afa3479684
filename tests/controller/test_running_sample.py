"""The usual sample in one compiled call each for levitation and feed
(`LevitationControl.running_sample`, `PropulsionControl.running_sample`) is the sample the
step-by-step path computes: the same state after it and the same commands (within 1e-12
relative: the matrix products inside one kernel may sum in another order than the same
products in separate kernels)."""
from __future__ import annotations

import numpy as np
import pytest

from controller import Controller
from controller.controller import (IMPLAUSIBLE, N_REAL_OUTPUTS, NOT_FINITE, NOT_RUNNING, SAMPLED,
                                   usual_sample)
from plant import Plant
from verification.twin import controller_inputs, plant_inputs

LEVITATION_STATE = ("x_hat", "xi", "u_prev", "u_applied", "reference", "ramping", "mode")
FEED_STATE = ("x_hat", "cov", "count", "thrust", "integral", "target", "holding", "mass")


def running_pair(samples: int, initial: str, external: dict) -> tuple[Controller, Controller,
                                                                       object]:
    """A controller after ``samples`` closed-loop samples, a copy of it, and the plant's
    outputs for the next sample."""
    plant, controller = Plant(), Controller()
    y = plant.reset(initial)
    for _ in range(samples):
        y = plant.step(plant_inputs(controller.step(controller_inputs(y, external)), {}), 1e-3)
    twin = Controller(controller.params)
    twin.restore(controller.snapshot())
    return controller, twin, y


@pytest.mark.parametrize("initial, samples, external", [
    ("levitating", 300, {"x_ref": 0.5}),  # moving, gap mode
    ("levitating", 300, {"x_ref": 0.5, "zero_power": True}),
    ("skids", 60, {"lev_on": True}),  # the references still ramping
])
def test_the_running_sample_is_the_step_by_step_sample(initial: str, samples: int,
                                                       external: dict) -> None:
    fast, steps, y = running_pair(samples, initial, external)
    inputs = controller_inputs(y, external)
    zero_power = bool(inputs.zero_power)
    if initial == "skids":
        assert fast.levitation.ramping  # the case the test is for
    lev, prop = steps.levitation, steps.propulsion
    lev.estimate(lev.measure(inputs.d_meas, inputs.i_meas))
    u_lev = lev.step(fast.references, True, zero_power)
    prop.estimate(inputs.x_meas, inputs.x_edge_age, float(lev.x_hat[0, 3]))
    u_prop, _ = prop.step(inputs.x_ref, bool(inputs.prop_on))

    u_lev_fast = fast.levitation.running_sample(inputs.d_meas, inputs.i_meas, fast.references,
                                                zero_power)
    u_prop_fast = fast.propulsion.running_sample(
        inputs.x_meas, inputs.x_edge_age, float(fast.levitation.x_hat[0, 3]), inputs.x_ref,
        bool(inputs.prop_on))
    assert u_lev_fast is not None and u_prop_fast is not None
    np.testing.assert_allclose(u_lev_fast, u_lev, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(u_prop_fast, u_prop, rtol=1e-12, atol=1e-15)
    for part, names in ((fast.levitation, LEVITATION_STATE), (fast.propulsion, FEED_STATE)):
        other = steps.levitation if part is fast.levitation else steps.propulsion
        for name in names:
            mine, theirs = getattr(part, name), getattr(other, name)
            if isinstance(mine, (str, bool)):
                assert mine == theirs, name
            else:
                np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-15, err_msg=name)


def test_a_sample_that_changes_the_mode_is_not_a_running_sample() -> None:
    controller, _, y = running_pair(50, "levitating", {})
    inputs = controller_inputs(y, {})
    before = controller.snapshot()
    assert controller.levitation.running_sample(inputs.d_meas, inputs.i_meas,
                                                controller.references, True) is None
    # nothing done: the caller takes the step-by-step path
    assert controller.snapshot().tobytes() == before.tobytes()


def _usual(controller: Controller, inputs: object, laws: np.ndarray | None = None,
           x_ref: float | None = None) -> tuple[int, np.ndarray]:
    out = np.full(N_REAL_OUTPUTS, -1.0)
    i = inputs
    status = usual_sample(
        controller.records, controller.levitation.laws if laws is None else laws,
        controller.propulsion.laws, i.d_meas, i.i_meas, i.x_meas, i.x_edge_age,
        np.array([i.z_ref, i.alpha_ref, i.beta_ref, i.delta_ref]),
        i.x_ref if x_ref is None else x_ref, bool(i.lev_on), bool(i.prop_on),
        bool(i.zero_power), out)
    return status, out


def test_the_usual_sample_is_the_two_running_samples() -> None:
    """`usual_sample` (Controller.step's first try and the FMU's compiled sample) leaves
    the record bit for bit where the per-part running samples leave it."""
    usual, parts, y = running_pair(300, "levitating", {"x_ref": 0.5})
    inputs = controller_inputs(y, {"x_ref": 0.5})
    status, out = _usual(usual, inputs)
    assert status == SAMPLED
    parts.references = np.array([inputs.z_ref, inputs.alpha_ref, inputs.beta_ref,
                                 inputs.delta_ref])
    parts.x_ref = inputs.x_ref
    u_lev = parts.levitation.running_sample(inputs.d_meas, inputs.i_meas, parts.references,
                                            False)
    u_prop = parts.propulsion.running_sample(inputs.x_meas, inputs.x_edge_age,
                                             float(parts.levitation.x_hat[0, 3]),
                                             inputs.x_ref, True)
    assert usual.snapshot().tobytes() == parts.snapshot().tobytes()
    assert out[:4].tolist() == u_lev.tolist() and out[4:8].tolist() == u_prop.tolist()


@pytest.mark.parametrize("case, expected", [
    ("landed", NOT_RUNNING), ("zero power asked", NOT_RUNNING), ("x_ref inf", IMPLAUSIBLE),
    ("gap nan", IMPLAUSIBLE), ("gain nan", NOT_FINITE)])
def test_a_sample_the_usual_sample_refuses_changes_nothing(case: str, expected: int) -> None:
    controller, _, y = running_pair(100, "levitating", {})
    inputs = controller_inputs(y, {"zero_power": case == "zero power asked"})
    laws, x_ref = controller.levitation.laws.copy(), None
    if case == "landed":
        controller.landed = True
    elif case == "x_ref inf":
        x_ref = np.inf
    elif case == "gap nan":
        inputs.d_meas = inputs.d_meas.copy()
        inputs.d_meas[2] = np.nan
    elif case == "gain nan":
        laws[0]["ki_gap"][1] = np.nan
    before = controller.snapshot()
    status, out = _usual(controller, inputs, laws, x_ref)
    assert status == expected
    assert controller.snapshot().tobytes() == before.tobytes()
    assert (out == -1.0).all()  # no outputs written
