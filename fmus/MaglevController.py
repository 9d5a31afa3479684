"""MaglevController FMU: the sampled controller of src/controller behind its interface table."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np
from maglev_fmi import TableSlave
from pythonfmu.enums import Fmi2Status

from controller import Controller, ControllerInputs, ControllerOutputs, ControllerParameters
from controller.interface import INPUTS, OUTPUTS, parameter_variables

FIELDS = [f.name for f in dataclasses.fields(ControllerParameters)]
D_MEAS, I_MEAS, SECTOR = ([f"{stem}[{i}]" for i in (1, 2, 3, 4)] for stem in ("d_meas", "i_meas",
                                                                               "sector"))
ESTIMATES = ("z_est", "alpha_est", "beta_est", "delta_est")
REALS = [v.name for v in INPUTS if v.type == "Real"]
SCALARS = ("z_ref", "alpha_ref", "beta_ref", "delta_ref", "x_ref", "x_meas", "lev_on",
           "prop_on", "zero_power")


class MaglevController(TableSlave):
    """DOF-wise PI-state levitation control and PI-cascade propulsion, sampled at Ts."""

    author = "maglev-cosim"
    description = "Levitation and propulsion controller of the maglev conveyor vehicle"
    inputs, outputs, parameters = INPUTS, OUTPUTS, parameter_variables()

    def __init__(self, **kwargs: Any) -> None:
        self.out = ControllerOutputs(np.zeros(4), np.zeros(4), np.zeros(4, dtype=int),
                                     np.zeros(4), 0.0, 0.0, 0.0, False, "")
        self.steps_per_sample = 0
        self.steps = 0
        self._vector_of = None
        super().__init__(**kwargs)

    real_names = tuple([f"u_lev[{i}]" for i in range(1, 5)] + [f"u_prop[{i}]" for i in range(1, 5)]
                       + list(ESTIMATES) + ["x_est", "v_x_est", "x_target"])

    def real_vector(self) -> np.ndarray:
        out = self.out
        if self._vector_of is not out:  # one vector per sample
            self._vector = np.concatenate((out.u_lev, out.u_prop, out.estimates,
                                           (out.x_est, out.v_x_est, out.x_target)))
            self._vector_of = out
        return self._vector

    def output_getter(self, name: str) -> Callable[[], Any]:
        stem, _, index = name.partition("[")
        if index:
            return lambda s=stem, i=int(index[:-1]) - 1: getattr(self.out, s)[i]
        if name in ESTIMATES:
            return lambda i=ESTIMATES.index(name): self.out.estimates[i]
        return lambda: getattr(self.out, name)

    def _inputs(self) -> ControllerInputs:
        v = self.values
        return ControllerInputs(
            d_meas=np.array([v[n] for n in D_MEAS], dtype=float),
            i_meas=np.array([v[n] for n in I_MEAS], dtype=float),
            sector=np.array([v[n] for n in SECTOR]),
            **{name: v[name] for name in SCALARS})

    def create(self) -> Controller:
        v = self.values
        params = ControllerParameters(**{name: v[name] for name in FIELDS})
        if self.model is not None and self.model.params == params:
            controller = self.model  # same design: only the inputs changed
            controller.reset()
        else:
            controller = Controller(params)
        self.out = controller.step(self._inputs())  # the first sample, at the start time
        return controller

    def advance(self, current_time: float, step_size: float) -> None:
        """Sample every Ts (an integer number of steps). Sensor faults the controller
        rides out are logged as warnings; a non-finite input is an error (Discard) after
        the controller has set its safe outputs."""
        ts = self.model.params.Ts
        ratio = ts / step_size if step_size > 0 else 0.0
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * ratio or (self.steps_per_sample
                                                      and n != self.steps_per_sample):
            raise ValueError(f"the communication step {step_size} s does not fit the sample time "
                             f"Ts = {ts} s: Ts must equal the step or be an integer multiple of "
                             f"it (and the step must stay the same)")
        self.steps_per_sample = n
        self.steps += 1
        if self.steps % n == 0:
            message = self.out.fault_message
            self.out = self.model.step(self._inputs())
            if self.out.fault and self.out.fault_message != message:
                self.report(f"{self.instance_name} at t={current_time + step_size} s: "
                            f"{self.out.fault_message}", Fmi2Status.warning)
        for name in REALS:
            if not math.isfinite(self.values[name]):
                raise ValueError(f"input {name} = {self.values[name]} is not finite")

    def state_items(self) -> dict[str, Any]:
        return {**super().state_items(), "out": self.out, "steps": self.steps,
                "steps_per_sample": self.steps_per_sample}
