"""Run in the clean room's running environment (only the FMUs' requirements and fmpy,
none of our code): the plan `plan.py` wrote, as a plain loop over fmpy's FMU2Slave in
the order our master calls (Gauss-Seidel: plant, then controller), on FMUs unpacked in
read-only folders. Saves the recorded rows; prints what the process imported.

    python fmpy_loop.py PLAN.json UNPACKED_FOLDER OUT.npy
"""
from __future__ import annotations

import bisect
import json
import sys
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

plan = json.loads(Path(sys.argv[1]).read_text())
unpacked, out = Path(sys.argv[2]), Path(sys.argv[3])
order, h = plan["order"], plan["step"]
n = round((plan["stop"] - plan["t0"]) / h)
h = (plan["stop"] - plan["t0"]) / n  # as the master: the last step lands on the stop time

fmus, variables = {}, {}
for name in order:
    folder = unpacked / Path(plan["fmus"][name]).stem
    md = read_model_description(str(folder / "modelDescription.xml"))
    variables[name] = {v.name: v for v in md.modelVariables}
    fmus[name] = FMU2Slave(guid=md.guid, unzipDirectory=str(folder), instanceName=name,
                           modelIdentifier=md.coSimulation.modelIdentifier)


def table_at(time: list, value: list, interpolation: str, t: float) -> float:
    """cosim.scenario.InputTable.at"""
    k = bisect.bisect_right(time, t) - 1
    if k < 0:
        return value[0]
    if k >= len(time) - 1 or interpolation == "hold":
        return value[k]
    return value[k] + (value[k + 1] - value[k]) * (t - time[k]) / (time[k + 1] - time[k])


def set_values(name: str, values: dict) -> None:
    for var, value in values.items():
        v, fmu = variables[name][var], fmus[name]
        setter = {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean,
                  "String": fmu.setString}[v.type]
        setter([v.valueReference], [value.encode() if v.type == "String" else value])


def get_value(name: str, var: str) -> float:
    v, fmu = variables[name][var], fmus[name]
    getter = {"Real": fmu.getReal, "Integer": fmu.getInteger, "Boolean": fmu.getBoolean}[v.type]
    return getter([v.valueReference])[0]


def inputs(name: str, t: float, ready: list) -> dict:
    """The inputs of ``name`` at t: from its connected outputs (of components in
    ``ready``), then its tables."""
    values = {var: get_value(src, out_var) for src, out_var, end, var in plan["links"]
              if end == name and src in ready}
    for variable, time, value, interpolation in plan["tables"]:
        comp, var = variable.split(".", 1)
        if comp == name:
            cast = {"Real": float, "Integer": int, "Boolean": bool}[variables[name][var].type]
            values[var] = cast(table_at(time, value, interpolation, t))
    return values


columns = [name.split(".", 1) for name in plan["names"][1:]]
rows = []


def record(t: float) -> None:
    rows.append([t] + [float(get_value(comp, var)) for comp, var in columns])


for name in order:
    fmus[name].instantiate(loggingOn=True)  # fmpy prints the FMUs' log
for name in order:
    fmus[name].setupExperiment(startTime=plan["t0"], stopTime=plan["stop"])
    fmus[name].enterInitializationMode()
    set_values(name, plan["start"][name])
ready: list = []
for name in order:
    set_values(name, inputs(name, plan["t0"], ready))
    fmus[name].exitInitializationMode()
    ready.append(name)
record(plan["t0"])
for k in range(n):
    t = plan["t0"] + k * h
    for name in order:
        set_values(name, inputs(name, t, order))
        fmus[name].doStep(currentCommunicationPoint=t, communicationStepSize=h)
    record(plan["stop"] if k + 1 == n else plan["t0"] + (k + 1) * h)
for name in order:
    fmus[name].terminate()
    fmus[name].freeInstance()
np.save(out, np.array(rows))
print(json.dumps({"numba": "numba" in sys.modules, "rows": len(rows)}))
