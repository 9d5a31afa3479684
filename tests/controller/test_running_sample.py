"""The usual sample in one compiled call each for levitation and feed
(`LevitationControl.running_sample`, `PropulsionControl.running_sample`) is the sample the
step-by-step path computes: the same state after it and the same commands (within 1e-12
relative: the matrix products inside one kernel may sum in another order than the same
products in separate kernels)."""
from __future__ import annotations

import numpy as np
import pytest

from controller import Controller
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
    lev = controller.levitation
    before = lev.x_hat
    assert lev.running_sample(inputs.d_meas, inputs.i_meas, controller.references, True) is None
    assert lev.x_hat is before  # nothing done: the caller takes the step-by-step path
