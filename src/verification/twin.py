"""Pure-Python twin of the product's co-simulation: Plant and Controller without FMI.

The same loop the master runs on the FMUs (Gauss-Seidel: plant, then controller on
the plant's new outputs; or Jacobi: both on the values of the last communication
point), wired by the interface names of plant/interface.py and controller/interface.py. It is the
reference the FMUs are checked against and the cost floor of the models.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from controller import Controller, ControllerInputs, ControllerOutputs, ControllerParameters
from controller import compiled as controller_kernels
from controller import interface as controller_interface
from plant import Payload, Plant, PlantInputs, PlantOutputs, PlantParameters
from plant import compiled as plant_kernels
from plant import interface as plant_interface
from plant.model import REAL_OUTPUT_INDEX

#: a schedule maps time (s) to the external inputs at that time: controller references
#: and switches (z_ref, ..., lev_on, prop_on, zero_power) and the payload of the plant
Schedule = Callable[[float], dict]

RECORDED = ("z", "alpha", "beta", "delta", "x", "v_x", "d[1]", "d[2]", "d[3]", "d[4]",
            "d_meas[1]", "i_meas[1]", "i_meas[2]", "i_meas[3]", "i_meas[4]", "x_meas",
            "F_prop", "F_prop_avg", "P_lev", "P_cu_lev", "P_cu_prop", "P_fe_lev", "P_fe_prop", "P_total")


def _quantities(variables: list) -> dict[str, int]:
    """Quantity (name without [i]) -> number of variables, in table order."""
    out: dict[str, int] = {}
    for v in variables:
        stem = v.name.partition("[")[0]
        out[stem] = out.get(stem, 0) + 1
    return out


# the wiring of the product system, from the interface tables: an input is fed by the
# other side's output of the same name (the system file connects exactly these)
_PLANT_OUTPUTS = _quantities(plant_interface.REAL_OUTPUTS)
_CONTROLLER_OUTPUTS = _quantities(controller_interface.OUTPUTS)
#: controller inputs fed by the plant: (name, first index in the Real outputs, count)
FROM_PLANT = tuple((stem, REAL_OUTPUT_INDEX[stem + ("[1]" if n > 1 else "")], n)
                   for stem, n in _quantities(controller_interface.INPUTS).items()
                   if stem in _PLANT_OUTPUTS)
#: plant inputs fed by the controller
FROM_CONTROLLER = tuple(stem for stem in _quantities(plant_interface.INPUTS)
                        if stem in _CONTROLLER_OUTPUTS)
#: the controller's other inputs (references and switches), set by the schedule
CONTROL_FIELDS = tuple(stem for stem in _quantities(controller_interface.INPUTS)
                       if stem not in _PLANT_OUTPUTS)
#: the plant's other inputs (the payload), set by the schedule
PAYLOAD_FIELDS = tuple(stem for stem in _quantities(plant_interface.INPUTS)
                       if stem not in _CONTROLLER_OUTPUTS)


def controller_inputs(out: PlantOutputs, external: dict) -> ControllerInputs:
    """Plant outputs and the schedule's references -> controller inputs."""
    r = out.real
    fed: dict[str, Any] = {stem: r[i:i + n].copy() if n > 1 else float(r[i])
                           for stem, i, n in FROM_PLANT}
    inputs = ControllerInputs(**fed)
    for name in CONTROL_FIELDS:
        if name in external:
            setattr(inputs, name, external[name])
    return inputs


def payload(external: dict) -> Payload:
    """The schedule's payload."""
    return Payload(float(external.get("payload_mass", 0.0)),
                   float(external.get("payload_x", 0.0)), float(external.get("payload_y", 0.0)))


def plant_inputs(out: ControllerOutputs, external: dict) -> PlantInputs:
    """Controller outputs and the schedule's payload -> plant inputs."""
    fed: dict[str, Any] = {stem: getattr(out, stem) for stem in FROM_CONTROLLER}
    fed.update({stem: float(external.get(stem, 0.0)) for stem in PAYLOAD_FIELDS})
    return PlantInputs(**fed)


def run(stop_time: float, schedule: Schedule | None = None, *,
        plant_params: PlantParameters | None = None,
        controller_params: ControllerParameters | None = None,
        initial: str = "levitating", step: float | None = None,
        algorithm: str = "gauss-seidel",
        inject: Callable[[float, ControllerInputs], None] | None = None
        ) -> dict[str, np.ndarray]:
    """Run the closed loop; return time series of `RECORDED` plant outputs plus
    ``time``, ``contact``, ``fault``, ``x_target``, ``v_x_est`` and ``u_lev[1..4]``.

    ``step`` is the communication step (default: the controller's Ts); Ts must be an
    integer multiple of it. ``inject(t, inputs)`` may corrupt the controller's inputs
    (sensor faults) before each sample. The kernels run compiled where numba compiles.
    """
    plant_kernels.compile_kernels()
    controller_kernels.compile_kernels()
    schedule = schedule or (lambda t: {})
    ctrl = Controller(controller_params)
    h = ctrl.params.Ts if step is None else step
    ratio = _steps_per_sample(ctrl.params.Ts, h)
    if algorithm not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"algorithm must be 'gauss-seidel' or 'jacobi', got {algorithm!r}")
    plant = Plant(plant_params)
    external = schedule(0.0)
    y = plant.reset(initial, payload=payload(external))

    def sampled(out: PlantOutputs, t: float, ext: dict) -> ControllerInputs:
        inputs = controller_inputs(out, ext)
        if inject is not None:
            inject(t, inputs)
        return inputs

    u = ctrl.step(sampled(y, 0.0, external))
    n = int(math.floor(stop_time / h + 1e-9))
    series = _Series()
    series.add(0.0, y, u)
    for k in range(n):  # as the master: external inputs of t_k for the step from t_k
        t_next = (k + 1) * h
        held = plant_inputs(u, external)
        if algorithm == "jacobi":
            now = sampled(y, k * h, external)
            y = plant.step(held, h)
            if (k + 1) % ratio == 0:
                u = ctrl.step(now)
        else:
            y = plant.step(held, h)
            if (k + 1) % ratio == 0:
                u = ctrl.step(sampled(y, k * h, external))
        external = schedule(t_next)
        series.add(t_next, y, u)
    return series.arrays()


def _steps_per_sample(ts: float, h: float) -> int:
    ratio = ts / h
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"controller sample time {ts} s is not a multiple of the step {h} s")
    return round(ratio)


class _Series:
    """The time series `run` returns, one point per communication step."""

    def __init__(self) -> None:
        self.values: dict[str, list] = {name: [] for name in RECORDED + (
            "time", "contact", "fault", "x_target", "v_x_est")}
        self.values.update({f"u_lev[{i}]": [] for i in range(1, 5)})

    def add(self, t: float, y: PlantOutputs, u: ControllerOutputs) -> None:
        series = self.values
        series["time"].append(t)
        for name in RECORDED:
            series[name].append(y[name])
        series["contact"].append(y.contact)
        series["fault"].append(u.fault)
        series["x_target"].append(u.x_target)
        series["v_x_est"].append(u.v_x_est)
        for i in range(4):
            series[f"u_lev[{i + 1}]"].append(u.u_lev[i])

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(values) for name, values in self.values.items()}
