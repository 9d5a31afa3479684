"""The same system and scenario in other masters: OSP libcosim, Ecos and FMPy's simulate_ssp.

    python -m cosim.other_masters {libcosim,ecos} SCENARIO --out run.npz [--stop T]
                                  [--record ...]

libcosim reads the system folder unchanged (`CosimExecution.from_ssp_file`, parameter
bindings applied, Jacobi fixed-step); scenario parameters become initial values and
scenario inputs are applied before each step with an override manipulator, which is
what our master does at t_k. Ecos (pip `ecospy`, a C++ engine) reads the system folder
zipped unchanged as an .ssp; scenario values are set through its Python API before
initialization and before each step. Ecos needs `libtbb.so.12`, which the pip package
`tbb` puts into the environment's lib/ folder, outside the loader's search path: it is
loaded first. libcosim aborts the process on an exception during initialization and
Ecos segfaults on a missing library, so callers that must survive run this module as a
subprocess.
"""
from __future__ import annotations

import argparse
import time as clock
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .scenario import Scenario, load_scenario
from .system import PRODUCT_SYSTEM, load_system

NS = 1_000_000_000


def run_libcosim(system_path: Path, scenario: Scenario, record: list[str],
                 stop_time: float | None = None) -> dict[str, Any]:
    """Run in libcosim; rows of the recorded Real outputs after each step (plus t0)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    stop = scenario.stop_time if stop_time is None else stop_time
    step_ns = int(round(scenario.step * NS))
    n = int(round((stop - scenario.start_time) / scenario.step))
    started = clock.perf_counter()
    execution = CosimExecution.from_ssp_file(str(system_path), step_size=step_ns)
    names = [spec.name for spec in load_system(system_path).components]
    index = {name: execution.slave_index_from_instance_name(name) for name in names}
    variables = {(c, v.name.decode()): v for c in names
                 for v in execution.slave_variables(index[c])}
    setters = {0: execution.real_initial_value, 1: execution.integer_initial_value,
               2: execution.boolean_initial_value, 3: execution.string_initial_value}
    for name, value in scenario.parameters.items():
        comp, _, var = name.partition(".")
        v = variables[(comp, var)]
        setters[v.type](index[comp], v.reference, value)
    manipulator = CosimManipulator.create_override()
    execution.add_manipulator(manipulator)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    override = {0: manipulator.slave_real_values, 1: manipulator.slave_integer_values,
                2: manipulator.slave_boolean_values}
    cast = {0: float, 1: int, 2: bool}
    inputs = []
    for table in scenario.inputs:
        comp, _, var = table.variable.partition(".")
        v = variables[(comp, var)]
        inputs.append((index[comp], v.reference, v.type, table))
    reads = [(index[c], variables[(c, var)].reference)
             for c, _, var in (name.partition(".") for name in record)]
    rows = []
    for k in range(n):
        t = scenario.start_time + k * scenario.step
        for slave, ref, kind, table in inputs:
            override[kind](slave, [ref], [cast[kind](table.at(t))])
        if not execution.step():
            break
        if k == 0:  # the observer holds the initial values only after the first step
            rows.append([np.nan] * len(reads))
        rows.append([observer.last_real_values(slave, [ref])[0] for slave, ref in reads])
    return {"rows": np.array(rows), "names": record, "wall_seconds":
            clock.perf_counter() - started, "steps": len(rows) - 1}


def run_ecos(system_path: Path, scenario: Scenario, record: list[str],
             stop_time: float | None = None, scratch: Path | None = None) -> dict[str, Any]:
    """Run in Ecos; rows of the recorded Real outputs at t0 and after each step."""
    import ctypes
    import sys
    import tempfile

    tbb = Path(sys.prefix) / "lib" / "libtbb.so.12"
    if tbb.is_file():
        ctypes.CDLL(str(tbb), mode=ctypes.RTLD_GLOBAL)
    from ecospy import EcosLib, EcosSimulation
    from fmpy import read_model_description

    from .wiring import parse_value

    EcosLib.set_log_level("warn")
    stop = scenario.stop_time if stop_time is None else stop_time
    n = int(round((stop - scenario.start_time) / scenario.step))
    folder = Path(scratch or tempfile.mkdtemp(prefix="maglev-ecos-"))
    started = clock.perf_counter()
    simulation = EcosSimulation(step_size=scenario.step,
                                ssp_path=str(packed(system_path, folder / "system.ssp")))
    variables = {f"{c.name}.{v.name}": v for c in load_system(system_path).components
                 for v in read_model_description(str(c.source)).modelVariables}
    setters = {"Real": simulation.set_real, "Integer": simulation.set_integer,
               "Enumeration": simulation.set_integer, "Boolean": simulation.set_bool,
               "String": simulation.set_string}

    def assign(name: str, value: Any) -> None:
        var = variables[name]
        setters[var.type](name.replace(".", "::", 1), parse_value(var, value, name))

    try:
        for name, value in scenario.parameters.items():
            assign(name, value)
        for table in scenario.inputs:
            assign(table.variable, table.at(scenario.start_time))
        simulation.init(start_time=scenario.start_time)
        identifiers = [name.replace(".", "::", 1) for name in record]
        rows = [[simulation.get_real(i) for i in identifiers]]
        for k in range(n):
            t = scenario.start_time + k * scenario.step
            for table in scenario.inputs:
                assign(table.variable, table.at(t))
            simulation.step(1)
            rows.append([simulation.get_real(i) for i in identifiers])
    finally:
        simulation.terminate()
    return {"rows": np.array(rows), "names": record, "wall_seconds":
            clock.perf_counter() - started, "steps": len(rows) - 1}


def packed(system_path: Path, archive: Path) -> Path:
    """The system folder as an .ssp archive (what fmpy's simulate_ssp reads)."""
    with zipfile.ZipFile(archive, "w") as z:
        z.write(system_path / "SystemStructure.ssd", "SystemStructure.ssd")
        for fmu in sorted((system_path / "resources").glob("*.fmu")):
            z.write(fmu, f"resources/{fmu.name}")
    return archive


def run_fmpy_ssp(system_path: Path, scenario: Scenario, stop_time: float | None = None,
                 scratch: Path | None = None) -> dict[str, Any]:
    """Run in FMPy's simulate_ssp (which ignores the .ssd's parameter bindings, so they
    are passed as a parameter set, leaving out String values, which it cannot set);
    scenario inputs are not applied."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    import tempfile

    stop = scenario.stop_time if stop_time is None else stop_time
    folder = Path(scratch or tempfile.mkdtemp(prefix="maglev-fmpy-ssp-"))
    archive = packed(system_path, folder / "system.ssp")
    bindings = ParameterSet(name="bindings")
    system = load_system(system_path)
    values = {f"{c.name}.{k}": v for c in system.components for k, v in c.parameters.items()}
    values.update({k: str(v) for k, v in scenario.parameters.items()})
    for name, value in values.items():
        if _ssp_type(value) != "String":  # simulate_ssp sets no String parameters
            bindings.parameters.append(Parameter(name=name, type=_ssp_type(value), value=value))
    started = clock.perf_counter()
    result = simulate_ssp(str(archive), stop_time=stop, step_size=scenario.step,
                          parameter_set=bindings)
    return {"result": result, "wall_seconds": clock.perf_counter() - started}


def _ssp_type(value: str) -> str:
    lowered = value.lower()
    if lowered in ("true", "false"):
        return "Boolean"
    try:
        float(value)
        return "Real" if any(ch in value for ch in ".eE") else "Integer"
    except ValueError:
        return "String"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("master", choices=["libcosim", "ecos"])
    parser.add_argument("scenario")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--stop", type=float)
    parser.add_argument("--system", type=Path, default=PRODUCT_SYSTEM)
    parser.add_argument("--record", nargs="+", default=["plant.d[1]", "plant.d[2]",
                                                        "plant.d[3]", "plant.d[4]"])
    args = parser.parse_args()
    run = {"libcosim": run_libcosim, "ecos": run_ecos}[args.master]
    out = run(args.system, load_scenario(args.scenario), args.record, args.stop)
    np.savez(args.out, rows=out["rows"], names=np.array(out["names"]),
             wall_seconds=out["wall_seconds"])


if __name__ == "__main__":
    main()
