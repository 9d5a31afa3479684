"""Drive a built FMU with fmpy in a fresh process: `python driver.py PROGRAM SPEC.json`.

Run by the FMU tests as a subprocess so that the FMU's own bundled packages are what
runs (this process never imports `plant` or `controller`). Prints one JSON object.
"""
from __future__ import annotations

import json
import math
import resource
import sys
from pathlib import Path
from typing import Any

from fmpy.fmi1 import FMICallException

from cosim.fmu import Component, FmuError


def start(spec: dict, name: str = "fmu", c: Component | None = None) -> Component:
    c = c or Component(spec["fmu"], name)
    c.instantiate()
    c.setup(0.0, spec.get("stop"))
    c.set({**spec.get("parameters", {}), **spec.get("start_inputs", {})})
    c.exit_initialization()
    return c


def run_steps(c: Component, steps: list[dict], record: list[str], t: float = 0.0
              ) -> tuple[list[list[Any]], float]:
    rows = []
    for step in steps:
        c.set(step.get("inputs", {}))
        c.do_step(t, step["h"])
        t += step["h"]
        values = c.get(record)
        rows.append([values[n] for n in record])
    return rows, t


def replay(spec: dict) -> dict:
    c = start(spec)
    first = c.get(spec["record"])
    rows, _ = run_steps(c, spec["steps"], spec["record"])
    c.terminate_and_free()
    return {"initial": [first[n] for n in spec["record"]], "rows": rows, "log": list(c.log)}


def state(spec: dict) -> dict:
    """Steps before the snapshot, then the rest twice (set state between), then a new
    instance restored from the serialized snapshot runs the rest a third time."""
    k = spec["snapshot_after"]
    c = start(spec)
    run_steps(c, spec["steps"][:k], spec["record"])
    t = sum(s["h"] for s in spec["steps"][:k])
    snapshot = c.get_state()
    data = c.serialize_state(snapshot)
    first, _ = run_steps(c, spec["steps"][k:], spec["record"], t)
    c.set_state(snapshot)
    second, _ = run_steps(c, spec["steps"][k:], spec["record"], t)
    c.free_state(snapshot)
    c.terminate_and_free()
    other = start(spec, "restored")
    other.set_state(other.deserialize_state(data))
    third, _ = run_steps(other, spec["steps"][k:], spec["record"], t)
    other.terminate_and_free()
    return {"first": first, "second": second, "third": third, "bytes": len(data)}


def bad(spec: dict) -> dict:
    """Run until the FMU refuses; report the failure; then check this process goes on."""
    result: dict[str, Any] = {"failed": None}
    c = Component(spec["fmu"], "fmu")
    try:
        start(spec, c=c)
        result["rows"], _ = run_steps(c, spec["steps"], spec.get("record", []))
    except FmuError as error:
        result["failed"] = {"function": error.function, "status": error.status,
                            "time": error.time, "message": str(error)}
    result["log"] = list(c.log)
    result["outputs_after"] = c.get(spec.get("record", [])) if not c.dead else None
    c.terminate_and_free()
    again = start({"fmu": spec["fmu"]}, "after")  # the host process is alive and well
    run_steps(again, [{"h": 1e-3}], [])
    again.terminate_and_free()
    result["alive"] = True
    return result


def instances(spec: dict) -> dict:
    """Two instances stepped interleaved with different inputs; then reset of one."""
    a, b = start(spec, "a"), start(spec, "b")
    rows_a, rows_b = [], []
    t = 0.0
    for step_a, step_b in zip(spec["steps_a"], spec["steps_b"]):
        rows_a += run_steps(a, [step_a], spec["record"], t)[0]
        rows_b += run_steps(b, [step_b], spec["record"], t)[0]
        t += step_a["h"]
    a.reset()
    a.setup(0.0)
    a.set({**spec.get("parameters", {}), **spec.get("start_inputs", {})})
    a.exit_initialization()
    again, _ = run_steps(a, spec["steps_a"], spec["record"])
    a.terminate_and_free()
    b.terminate_and_free()
    return {"a": rows_a, "b": rows_b, "a_after_reset": again}


def cycles(spec: dict) -> dict:
    """Instantiate, step, free many times; resident memory before and after (kB)."""
    def rss() -> int:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    for i in range(5):  # warm-up: imports, caches
        c = start(spec, f"warm{i}")
        run_steps(c, spec["steps"], [])
        c.terminate_and_free()
    before = rss()
    for i in range(spec["n"]):
        c = start(spec, f"cycle{i}")
        run_steps(c, spec["steps"], [])
        c.terminate_and_free()
    return {"rss_before_kb": before, "rss_after_kb": rss(), "n": spec["n"]}


def libcosim(spec: dict) -> dict:
    """Load, initialize and step the FMU in OSP libcosim; outputs after each step."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ns = 1_000_000_000
    h = spec["steps"][0]["h"]
    execution = CosimExecution.from_step_size(step_size=int(round(h * ns)))
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=spec["fmu"], instance_name="fmu"))
    refs = {v.name.decode(): (v.reference, v.type) for v in execution.slave_variables(index)}
    setters = {0: execution.real_initial_value, 1: execution.integer_initial_value,
               2: execution.boolean_initial_value, 3: execution.string_initial_value}
    for name, value in {**spec.get("parameters", {}), **spec.get("start_inputs", {})}.items():
        ref, kind = refs[name]
        setters[kind](index, ref, value)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    reals = [refs[n][0] for n in spec["record"]]
    rows = []
    for _ in spec["steps"]:
        if not execution.step():
            return {"rows": rows, "error": "step failed"}
        rows.append(observer.last_real_values(index, reals))
    return {"rows": rows}


def tamper(spec: dict) -> dict:
    """A serialized state with flipped bytes, cut short, or from the other FMU: each is
    refused, and the instance afterwards steps exactly as it would have without them."""
    import random

    c = start(spec)
    run_steps(c, spec["steps"][:10], [])
    t = 10 * spec["steps"][0]["h"]
    data = c.serialize_state(c.get_state())
    foreign = start({"fmu": spec["foreign"]}, "foreign")
    foreign_data = foreign.serialize_state(foreign.get_state())
    foreign.terminate_and_free()
    positions = random.Random(spec.get("seed", 1)).sample(range(len(data)), spec["n_flips"])
    cases = {f"flip {p}": data[:p] + bytes([data[p] ^ 0x10]) + data[p + 1:] for p in positions}
    cases |= {"empty": b"", "header only": data[:40], "one byte short": data[:-1],
              "one byte more": data + b"\0", "other FMU": foreign_data}
    accepted = []
    for name, blob in cases.items():
        try:
            c.deserialize_state(blob)
            accepted.append(name)
        except FmuError as error:
            if error.status != "error":
                accepted.append(f"{name}: {error.status}")
            c.dead = ""  # a refused state is an fmi2Error that changes nothing
    rest = spec["steps"][10:]
    after, _ = run_steps(c, rest, spec["record"], t)
    c.set_state(c.deserialize_state(data))
    again, _ = run_steps(c, rest, spec["record"], t)
    c.terminate_and_free()
    return {"accepted": accepted, "cases": len(cases), "after": after, "again": again,
            "log": list(c.log)[-3:]}


def misuse(spec: dict) -> dict:
    """Calls out of order: each answered fmi2Error (status names per call)."""
    c = start(spec)
    h = spec["steps"][0]["h"]
    statuses: dict[str, str] = {}

    def attempt(name: str, call: Any) -> None:
        try:
            call()
            statuses[name] = "ok"
        except FmuError as error:
            statuses[name] = error.status
        c.dead = ""

    run_steps(c, spec["steps"][:3], [])
    attempt("repeated communication point", lambda: c.do_step(2 * h, h))
    attempt("skipped ahead to 5 s", lambda: c.do_step(5.0, h))
    attempt("parameter after initialization", lambda: c.set(spec["parameter"]))
    attempt("next step on time", lambda: c.do_step(3 * h, h))
    c._call("terminate")
    attempt("doStep after terminate", lambda: c.do_step(4 * h, h))
    attempt("setReal after terminate", lambda: c.set(spec["input"]))
    attempt("getReal after terminate", lambda: c.get(spec["record"]))
    c.terminate_and_free()
    return {"statuses": statuses, "log": list(c.log)}


def served(spec: dict) -> dict:
    """Gets and sets in stepping mode, which the binary answers from the values the
    Python side shares: each refused value, the state taken after a set, Booleans."""
    import gc

    c = start(spec)
    run_steps(c, [{"h": 1e-3}], [])
    name, good = spec["input"], spec["good"]
    answers: dict[str, Any] = {}
    python_calls: list[str] = []  # the gets and sets that reached the Python instance
    instance, = [o for o in gc.get_objects() if type(o).__name__ == "Instance"
                 and hasattr(o, "shared_address")]
    for method in ("get_real", "get_integer", "get_boolean", "set_real", "set_integer",
                   "set_boolean"):
        original = getattr(instance, method)

        def counted(*args: Any, method: str = method, inner: Any = original) -> int:
            python_calls.append(method)
            return inner(*args)
        setattr(instance, method, counted)  # the binary calls the instance's attribute

    def attempt(label: str, call: Any) -> None:
        python_calls.clear()
        try:
            call()
            answers[label] = "ok"
        except FmuError as error:
            answers[label] = error.status
        answers[label + ": answered by Python"] = python_calls[:]
        c.dead = ""  # a refused value is an fmi2Error that changes nothing
        answers[label + ": value after"] = c.get([name])[name]

    attempt("good", lambda: c.set({name: good}))
    for label, value in spec["bad"].items():
        attempt(label, lambda value=value: c.set({name: value}))
    pair = c.writer(c.variable(name).type, [c.variable(n).valueReference
                                            for n in (name, spec["other"])])
    attempt("pair with a bad second value", lambda: pair([spec["other_good"],
                                                          spec["other_bad"]]))
    state = c.get_state()  # holds `good`, set without a Python call
    c.set({name: spec["other_good"]})
    c.set_state(state)
    answers["after set_state"] = c.get([name])[name]
    # a doStep takes the inputs the binary was given: also after a refused doStep, and a
    # state taken after the step holds them
    other = spec["other"]
    c.set({other: spec["other_good"]})
    try:
        c.do_step(1e-3, math.nan)
        answers["step of nan s"] = "ok"
    except FmuError as error:
        answers["step of nan s"] = error.status
    c.dead = ""
    answers["served set after a refused step"] = c.get([other])[other]
    c.do_step(1e-3, 1e-3)
    stepped = c.get_state()
    c.set({other: type(spec["other_good"])(0)})
    c.set_state(stepped)
    answers["served set in the state after a step"] = c.get([other])[other]
    if "boolean" in spec:
        flag = c.variable(spec["boolean"]).valueReference
        c._call("setBoolean", [flag], [2])  # any non-zero fmi2Boolean is true
        answers["boolean set to 2"] = c.get([spec["boolean"]])[spec["boolean"]]
    before = c.get([spec["output"]])[spec["output"]]
    c._call("terminate")
    answers["output after terminate equals before"] = (
        c.get([spec["output"]])[spec["output"]] == before)
    c.terminate_and_free()
    return {"answers": answers, "log": list(c.log)}


def initial_dependencies(spec: dict) -> dict:
    """For each input: which outputs change at the end of initialization when that input
    alone is changed in initialization mode (a fresh instance each)."""
    probe = Component(spec["fmu"], "probe")
    outputs = [v.name for v in probe.description.modelVariables if v.causality == "output"]
    probe.terminate_and_free()

    def initial_outputs(name: str, changes: dict) -> dict:
        c = start({"fmu": spec["fmu"], "start_inputs": {**spec["base"], **changes}}, name)
        values = c.get(outputs)
        c.terminate_and_free()
        return values

    base = initial_outputs("base", {})
    changed = {}
    for k, (variable, value) in enumerate(spec["changes"].items()):
        after = initial_outputs(f"changed{k}", {variable: value})
        changed[variable] = sorted(n for n in outputs if after[n] != base[n])
    return {"changed": changed}


def float_time(spec: dict) -> dict:
    """Plant and controller Gauss-Seidel for spec["steps"] steps of h, with the time as
    an integer count (t = k h) or accumulated in floating point (t += h), optionally
    ending with a remainder step; the plant's z after every step."""
    h, n = spec["h"], spec["steps"]
    plant, ctrl = start({"fmu": spec["plant"]}, "plant"), start({"fmu": spec["controller"]},
                                                               "controller")
    links = {name: name for name in spec["plant_to_controller"]}
    back = {name: name for name in spec["controller_to_plant"]}
    z, t = [], 0.0
    times = [k * h for k in range(n)] if not spec["accumulate"] else None
    steps = [(times[k] if times else None, h) for k in range(n)]
    if spec.get("remainder"):
        steps.append((None, spec["remainder"]))
    for fixed, step in steps:
        t = fixed if fixed is not None else t
        plant.do_step(t, step)
        ctrl.set(plant.get(links))
        ctrl.do_step(t, step)
        plant.set(ctrl.get(back))
        z.append(plant.get(["z"])["z"])
        t = t + step
    plant.terminate_and_free()
    ctrl.terminate_and_free()
    return {"z": z, "t_end": t, "log": list(plant.log) + list(ctrl.log)}


def reach_python(c: Component, spec: dict, call: str, t: float, h: float) -> None:
    """One of `interleaved`'s calls at communication point ``t`` (next step ``h``)."""
    if call == "state":
        state = c.get_state()
        c.set_state(state)
        c.free_state(state)
    elif call == "get parameter":
        c.get([spec["parameter"]])
    else:  # refused, straight through fmpy (Component ends after an error)
        try:
            if call == "refused set":
                c._slave.setReal([c.variable(spec["input"]).valueReference], [math.nan])
            else:  # "step off the point"
                c._slave.doStep(t + 0.5, h)
        except FMICallException:
            return
        raise AssertionError(f"{call} was accepted")


def interleaved(spec: dict) -> dict:
    """`replay`, with calls that reach the FMU's Python before the steps named in
    ``spec["calls"]`` (step index -> call): a state round trip, a refused set, a get of a
    parameter, a doStep off the communication point (refused). The log's count of the
    doSteps the binary took is in the result, the warnings the FMU logged, and whether
    the process imported numba and scipy."""
    c, t, rows, done = start(spec), 0.0, [], 0
    calls = {int(k): call for k, call in spec.get("calls", {}).items()}
    steps = spec["steps"]
    for k in sorted(calls) + [len(steps)]:
        part, t = run_steps(c, steps[done:k], spec["record"], t)
        rows += part
        done = k
        if k in calls:
            reach_python(c, spec, calls[k], t, steps[k]["h"])
    warnings = list(c.warnings)
    c.terminate_and_free()
    taken = [line for line in c.log if "doSteps were taken" in line]
    return {"rows": rows, "native": int(taken[-1].split()[2]) if taken else None,
            "warnings": warnings, "numba": "numba" in sys.modules,
            "scipy": "scipy" in sys.modules}


def after_a_freed_instance(spec: dict) -> dict:
    """An instance instantiated and freed at once (its unpack folder removed), then
    `interleaved` in a second instance of the same FMU; and which of the packages a
    start from what the build kept needs not were imported."""
    first = Component(spec["fmu"], "first")
    first.instantiate()
    unpacked = first._unzipped
    first.terminate_and_free()
    result = interleaved(spec)
    result["first folder gone"] = not Path(unpacked).exists()
    result["imported"] = sorted(m for m in ("scipy.optimize", "control") if m in sys.modules)
    return result


if __name__ == "__main__":
    program, path = sys.argv[1], sys.argv[2]
    with open(path) as f:
        print(json.dumps(globals()[program](json.load(f))))
