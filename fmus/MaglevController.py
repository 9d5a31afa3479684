"""MaglevController FMU: the sampled controller of src/controller behind its interface table."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np
from controller_native import HOLD, MISFIT, ControllerNative, steps_per_sample
from fmi_calls import WARNING
from fmi_shared import Shared
from fmi_slave import TableSlave
from fmu_state import items_of

from controller import Controller, ControllerInputs, ControllerOutputs, ControllerParameters
from controller import store
from controller.controller import N_REAL_OUTPUTS, STATE_DTYPE, real_outputs
from controller.interface import INPUTS, OUTPUTS, parameter_variables

FIELDS = [f.name for f in dataclasses.fields(ControllerParameters)]
#: the design of the default parameters, made when the FMU was built: read at import in a
#: build (its slavemodule.txt beside this file), not where this module is imported from
#: fmus/, so that instances with those parameters skip the design
BUILD = Path(__file__).resolve().parent
if (BUILD / "slavemodule.txt").is_file():
    store.remember(BUILD / "designs.json")


def _no_outputs() -> ControllerOutputs:
    return ControllerOutputs(np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int64), np.zeros(4),
                             0.0, 0.0, 0.0, False, "")


class MaglevController(TableSlave):
    """DOF-wise PI-state levitation control and PI-cascade propulsion, sampled at Ts."""

    author = "maglev-cosim"
    description = "Levitation and propulsion controller of the maglev conveyor vehicle"
    inputs, outputs, parameters = INPUTS, OUTPUTS, parameter_variables()

    def __init__(self, **kwargs: Any) -> None:
        self._take(_no_outputs())
        self.steps_per_sample = 0
        self.steps = 0
        super().__init__(**kwargs)

    def output_getter(self, name: str) -> Callable[[], Any]:
        return lambda: getattr(self.out, name)

    def _take(self, out: ControllerOutputs) -> None:
        """Hold ``out`` as the outputs, with its Real outputs as one vector."""
        self.out = out
        self.real_outputs = np.empty(N_REAL_OUTPUTS)
        real_outputs(out.u_lev, out.u_prop, out.estimates, out.x_est, out.v_x_est, out.x_target,
                     self.real_outputs)
        self.boolean_outputs = np.array([out.fault])

    def output_vector(self, type_: str) -> np.ndarray:
        return (self.real_outputs if type_ == "Real" else self.out.comm if type_ == "Integer"
                else self.boolean_outputs)

    def _inputs(self) -> ControllerInputs:
        return self.input_record(ControllerInputs)

    def create(self) -> Controller:
        v = self.values
        params = ControllerParameters(**{name: v[name] for name in FIELDS})
        if self.model is not None and self.model.params == params:
            controller = self.model  # same design: only the inputs changed
            controller.reset()
        else:
            controller = Controller(params)
        self.steps = self.steps_per_sample = 0
        self._take(controller.step(self._inputs()))  # the first sample, at the start time
        return controller

    def advance(self, current_time: float, step_size: float) -> None:
        """Sample every Ts (an integer number of steps, `steps_per_sample`). Sensor faults
        the controller rides out are logged as warnings. A sample whose commands are not
        finite (only possible with extreme tuning) is refused and undone. A step below
        `controller_native.REMAINDER` Ts (a master's accumulated round-off) takes no sample
        and holds the outputs."""
        ts = self.model.params.Ts
        n = steps_per_sample(ts, step_size, self.steps_per_sample)
        if n == HOLD:
            return
        if n == MISFIT:
            raise ValueError(f"the communication step {step_size} s does not fit the sample time "
                             f"Ts = {ts} s: Ts must equal the step or be an integer multiple of "
                             f"it (and the step must stay the same)")
        if (self.steps + 1) % n == 0:
            before, message, held = self.model.undo_point(), self.out.fault_message, self.out
            out = self.model.step(self._inputs())
            self._take(out)
            if not self.outputs_finite():
                self.model.undo(before)
                self._take(held)
                raise ValueError("the control law gave non-finite commands (check the tuning "
                                 "parameters)")
            if out.fault and out.fault_message != message:
                self.report(f"{self.instance_name} at t={current_time + step_size} s: "
                            f"{out.fault_message}", WARNING)
        self.steps_per_sample = n
        self.steps += 1

    def state_items(self) -> dict[str, Any]:
        out = self.out
        model = self.model.snapshot() if self.model is not None else np.zeros((), STATE_DTYPE)
        return {**items_of(model), "out.u_lev": out.u_lev, "out.u_prop": out.u_prop,
                "out.comm": np.asarray(out.comm, dtype=np.int64), "out.estimates": out.estimates,
                "out.x_est": float(out.x_est), "out.v_x_est": float(out.v_x_est),
                "out.x_target": float(out.x_target), "out.fault": bool(out.fault),
                "out.fault_message": out.fault_message, "steps": self.steps,
                "steps_per_sample": self.steps_per_sample}

    def load_state(self, items: Any) -> None:
        self.model.restore(items)
        self._take(ControllerOutputs(np.array(items["out.u_lev"]), np.array(items["out.u_prop"]),
                                     np.array(items["out.comm"]),
                                     np.array(items["out.estimates"]),
                                     items["out.x_est"], items["out.v_x_est"],
                                     items["out.x_target"], items["out.fault"],
                                     items["out.fault_message"]))
        self.steps, self.steps_per_sample = items["steps"], items["steps_per_sample"]

    def native_problem(self) -> str:
        return ControllerNative.problem(self.fmu_root)

    def native_step(self, time: float, shared: Shared) -> tuple[int, int] | None:
        if self.model is None or not self.steps_per_sample:
            return None  # (after a step: the native step keeps its steps per sample)
        if self.native is None:
            function = ControllerNative.address(self.fmu_root)
            if function is None:
                return None
            self.native = ControllerNative(function, shared.tables, shared.reference_of,
                                            [v.name for v in OUTPUTS if v.type == "Real"])
        self.native.load(self.model, self.steps, self.steps_per_sample, time)
        return self.native.function, self.native.context.address

    def native_pull(self) -> float:
        outputs, self.steps, time = self.native.pull()
        if outputs is not None:  # a sample was taken: its outputs, without a fault
            self._take(ControllerOutputs(outputs[0:4], outputs[4:8], np.zeros(4, np.int64),
                                         outputs[8:12], float(outputs[12]), float(outputs[13]),
                                         float(outputs[14]), False, ""))
        return time
