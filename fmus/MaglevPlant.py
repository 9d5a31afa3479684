"""MaglevPlant FMU: the vehicle of src/plant behind the interface table of plant.interface."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from fmi_shared import Shared
from fmi_slave import TableSlave
from fmu_state import items_of
from plant_native import PlantNative

from plant import Payload, Plant, PlantInputs, PlantParameters
from plant import store
from plant.interface import INPUTS, OUTPUTS, parameter_variables
from plant.model import REAL_OUTPUT_INDEX, STATE_DTYPE, PlantOutputs

FIELDS = [f.name for f in dataclasses.fields(PlantParameters)]
#: the plant's set-up results for its default parameters, computed when the FMU was
#: built (resources/kept/): read into memory, never written, in a build (its
#: slavemodule.txt beside this file), not where this module is imported from fmus/
BUILD = Path(__file__).resolve().parent
if (BUILD / "slavemodule.txt").is_file():
    store.remember(BUILD / "kept")
#: the Integer parameters that select a name, and their names
CHOICES = {v.name: v.choices for v in parameter_variables() if v.choices is not None}


class MaglevPlant(TableSlave):
    """Maglev conveyor vehicle: 7-DOF two-body mechanics, magnets, drives, sensors, losses."""

    author = "maglev-cosim"
    description = "Magnetically levitated conveyor vehicle (plant)"
    inputs, outputs, parameters = INPUTS, OUTPUTS, parameter_variables()

    def __init__(self, **kwargs: Any) -> None:
        self._take(PlantOutputs(np.zeros(len(REAL_OUTPUT_INDEX)), np.zeros(4, dtype=int), False))
        super().__init__(**kwargs)

    def _take(self, out: PlantOutputs) -> None:
        """Hold ``out`` as the outputs, with the Boolean one as an array."""
        self.out, self.boolean_outputs = out, np.array([out.contact])

    def output_vector(self, type_: str) -> np.ndarray:
        out = self.out
        return (out.real if type_ == "Real" else out.sector if type_ == "Integer"
                else self.boolean_outputs)

    def _inputs(self) -> PlantInputs:
        return self.input_record(PlantInputs)

    def create(self) -> Plant:
        v = {**self.values, **{name: names[self.values[name]] for name, names in CHOICES.items()}}
        params = PlantParameters(**{name: v[name] for name in FIELDS})
        same = self.model is not None and self.model.params == params
        plant = self.model if same else Plant(params)
        inputs = self._inputs()
        self._take(plant.reset(v["initial_condition"], x=v["initial_x"], speed=v["initial_speed"],
                               payload=Payload(inputs.payload_mass, inputs.payload_x,
                                               inputs.payload_y)))
        return plant

    def advance(self, current_time: float, step_size: float) -> None:
        self._take(self.model.step(self._inputs(), step_size))

    def native_problem(self) -> str:
        return PlantNative.problem(self.fmu_root)

    def state_items(self) -> dict[str, Any]:
        return items_of(self.model.snapshot() if self.model is not None
                        else np.zeros((), STATE_DTYPE))

    def load_state(self, items: Any) -> None:
        self.model.restore(items)
        self._take(self.model.outputs)

    def native_pull(self) -> float:
        time = self.native.pull(self.model)
        self._take(self.model.outputs)
        return time

    def native_step(self, time: float, shared: Shared) -> tuple[int, int] | None:
        if self.model is None or self.model.last_stepper is None:
            return None  # (after a step: the native step continues with its step size)
        if self.native is None:
            function = PlantNative.address(self.fmu_root)
            if function is None:
                return None
            self.native = PlantNative(function, shared.tables, shared.reference_of)
        self.native.load(self.model, time)
        return self.native.function, self.native.context.address


def keep_set_up_results() -> int:
    """Compute the set-up results of the default parameters into kept/, at build time
    (fmus/build_fmu.py, in the FMU's folder): the rest on the skids and the steppers of
    the first steps from either initial condition, so that an FMU started so needs
    neither scipy.optimize nor the matrix exponentials. The number of files kept."""
    store.STORE = BUILD / "kept"
    try:
        for initial in range(len(CHOICES["initial_condition"])):
            slave = MaglevPlant(instance_name="build", resources=str(BUILD))
            slave.values["initial_condition"] = initial
            if slave.build():
                raise RuntimeError(f"the default parameters do not build: {slave.build()}")
            for k in range(3):
                slave.advance(k * 1e-3, 1e-3)
    finally:
        store.STORE = None
    return len(list((BUILD / "kept").glob("*.npz")))
