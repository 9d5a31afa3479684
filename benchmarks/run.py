"""Speed, accuracy and memory of the co-simulation, side by side in one run: `make bench`.

    python benchmarks/run.py [--repeat 3] [--out benchmarks/results.json]

Every timing is the median of `--repeat` runs on this machine in this invocation;
the other masters run in fresh processes (libcosim aborts its process on some errors,
and each FMU then runs its own bundled code). Nothing here is asserted: CI does not
run it. The README's performance section quotes the numbers.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any, Callable


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.master import simulate  # noqa: E402
from cosim.observers import CallTimer, Observer  # noqa: E402
from cosim.scenario import load_scenario  # noqa: E402
from cosim.system import PRODUCT_SYSTEM, load_system  # noqa: E402

SCENARIO = "feed-2m"  # 8 s: the 2 m feed move with rail joints
FINE_STOP = 2.0  # s simulated at h = 0.1 ms (the first 2 s of the move)


def median_time(run: Callable[[], Any], repeat: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def in_fresh_process(code: str) -> dict:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, cwd=ROOT, timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def ours(step: float, stop: float, repeat: int, algorithm: str = "gauss-seidel",
         python_loop: bool = False) -> dict:
    """Our master in this process; with ``python_loop`` the step loop runs as the Python
    algorithms (an observer beside the recorder turns the compiled loop off)."""
    scenario = load_scenario(SCENARIO)
    system = load_system(PRODUCT_SYSTEM)
    overrides = {"controller.Ts": step}
    observers = [Observer()] if python_loop else []
    # warm imports and the modules compiled ahead of time (FMUs, step loop)
    simulate(system, scenario, stop_time=100 * step, step=step, overrides=overrides,
             observers=observers)
    median, times = median_time(lambda: simulate(system, scenario, step=step, stop_time=stop,
                                                 overrides=overrides, algorithm=algorithm,
                                                 observers=observers),
                                repeat)
    return {"simulated_s": stop, "wall_s": median, "runs": times,
            "wall_per_simulated_s": median / stop, "real_time_factor": stop / median}


FMPY_PROCESS = "fmpy simulate_ssp (python -c 'run_fmpy_ssp(...)' on feed-2m)"


def whole_process(repeat: int) -> dict:
    """What a user waits for: `maglev run` and the other masters as whole processes (start,
    imports, FMU load, initialization, the run, writing), median wall seconds."""
    fresh = "maglev run feed-2m --no-plot, first run: FMUs copied anew, empty HOME"
    plain = "maglev run feed-2m --no-plot, doSteps in plain Python (MAGLEV_NATIVE_STEPS=0)"
    commands = {
        "maglev run feed-2m": ["-m", "cosim.cli", "run", SCENARIO, "--quiet"],
        fresh: ["-m", "cosim.cli", "run", SCENARIO, "--quiet", "--no-plot"],
        plain: ["-m", "cosim.cli", "run", SCENARIO, "--quiet", "--no-plot"],
        "maglev run feed-2m --no-plot": ["-m", "cosim.cli", "run", SCENARIO, "--quiet",
                                         "--no-plot"],
        "maglev run feed-2m --stop 0.001 --no-plot (fixed cost)": [
            "-m", "cosim.cli", "run", SCENARIO, "--quiet", "--no-plot", "--stop", "0.001"],
        "libcosim (python -m cosim.other_masters libcosim feed-2m)": [
            "-m", "cosim.other_masters", "libcosim", SCENARIO],
        FMPY_PROCESS: ["-c", "from cosim.other_masters import run_fmpy_ssp; "
                             "from cosim.scenario import load_scenario; "
                             "from cosim.system import PRODUCT_SYSTEM; "
                             f"run_fmpy_ssp(PRODUCT_SYSTEM, load_scenario('{SCENARIO}'))"],
    }
    out = {}
    for label, command in commands.items():
        times = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as folder:
                target = ([] if command[0] == "-c" else
                          ["--out", str(Path(folder) / "run.npz")] if "cosim.other_masters" in command
                          else ["--out", folder])
                env = dict(os.environ)
                if label == fresh:  # nothing of an earlier run to find
                    shutil.copytree(PRODUCT_SYSTEM, Path(folder) / "system")
                    (Path(folder) / "home").mkdir()
                    target += ["--system", str(Path(folder) / "system")]
                    env.update(HOME=str(Path(folder) / "home"),
                               XDG_CACHE_HOME=str(Path(folder) / "home" / ".cache"))
                elif label == plain:
                    env["MAGLEV_NATIVE_STEPS"] = "0"
                start = time.perf_counter()
                subprocess.run([sys.executable, *command, *target], check=True, cwd=ROOT,
                               capture_output=True, timeout=3600, env=env)
                times.append(time.perf_counter() - start)
        out[label] = {"wall_s": statistics.median(times), "runs": times}
    return out


def libcosim(repeat: int) -> dict:
    runs = [in_fresh_process(f"""
        import json, time
        from cosim.other_masters import run_libcosim
        from cosim.scenario import load_scenario
        from cosim.system import PRODUCT_SYSTEM
        start = time.perf_counter()
        out = run_libcosim(PRODUCT_SYSTEM, load_scenario("{SCENARIO}"), ["plant.d[1]"])
        print(json.dumps({{"wall_s": time.perf_counter() - start, "steps": out["steps"]}}))
        """) for _ in range(repeat)]
    times = [r["wall_s"] for r in runs]
    stop = load_scenario(SCENARIO).stop_time
    return {"simulated_s": stop, "wall_s": statistics.median(times), "runs": times,
            "steps": runs[0]["steps"], "wall_per_simulated_s": statistics.median(times) / stop}


def fmpy_ssp(repeat: int) -> dict:
    runs = [in_fresh_process(f"""
        import json, time
        from cosim.other_masters import run_fmpy_ssp
        from cosim.scenario import load_scenario
        from cosim.system import PRODUCT_SYSTEM
        start = time.perf_counter()
        out = run_fmpy_ssp(PRODUCT_SYSTEM, load_scenario("{SCENARIO}"))
        print(json.dumps({{"wall_s": time.perf_counter() - start, "rows": len(out["result"])}}))
        """) for _ in range(repeat)]
    times = [r["wall_s"] for r in runs]
    stop = load_scenario(SCENARIO).stop_time
    return {"simulated_s": stop, "wall_s": statistics.median(times), "runs": times,
            "rows": runs[0]["rows"], "wall_per_simulated_s": statistics.median(times) / stop}


def twin(repeat: int) -> dict:
    from verification.twin import run
    stop = load_scenario(SCENARIO).stop_time

    def go() -> None:
        run(stop, lambda t: {"x_ref": 2.0 if t >= 0.2 else 0.0})
    go()
    median, times = median_time(go, repeat)
    return {"simulated_s": stop, "wall_s": median, "runs": times,
            "wall_per_simulated_s": median / stop, "real_time_factor": stop / median}


def breakdown(repeat: int, stop: float = 4.0) -> dict:
    """Where the wall time of one of our runs goes: each component's doStep (its Python
    model behind its FMU binary), the get/set calls, and the master's own bookkeeping,
    timed by a `CallTimer` observer (which needs the Python step loop: compiled, the
    master's calls cannot be wrapped); of ``repeat`` runs, the one of median wall time (so
    that its parts add up to it)."""
    runs = []
    for _ in range(repeat):
        timer = CallTimer()
        result = simulate(load_system(PRODUCT_SYSTEM), load_scenario(SCENARIO), stop_time=stop,
                          observers=[timer])
        parts = {"plant.doStep": 0.0, "controller.doStep": 0.0, "get/set": 0.0}
        for (component, call), seconds in timer.seconds.items():
            parts[f"{component}.doStep" if call == "doStep" else "get/set"] += seconds
        total = result.metadata["wall_seconds"]
        parts["master (init, bookkeeping, recording)"] = total - sum(parts.values())
        runs.append((total, parts))
    total, parts = sorted(runs, key=lambda run: run[0])[len(runs) // 2]
    return {"simulated_s": stop, "wall_s": total, "runs": [run[0] for run in runs],
            "seconds": parts, "share": {k: v / total for k, v in parts.items()}}


def step_costs(repeat: int) -> dict:
    """Plant.step at dt = 1 ms and Controller.step (one sample, Ts = 1 ms) in a levitating
    closed loop, microseconds each, at standstill and cruising at 10 m/s; the kernels
    compiled, or plain Python under NUMBA_DISABLE_JIT=1 (set before numba's import)."""
    from verification.twin import controller_inputs, plant_inputs
    from controller import Controller
    from controller.compiled import compile_kernels as compile_controller
    from plant import Plant
    from plant.compiled import compile_kernels as compile_plant

    compile_plant(), compile_controller()
    out: dict[str, dict[str, float]] = {"plant": {}, "controller": {}}
    for label, speed in (("standstill", 0.0), ("10 m/s", 10.0)):
        def go(speed: float = speed) -> tuple[float, float]:
            plant, ctrl = Plant(), Controller()
            y = plant.reset(speed=speed)
            spent = [0.0, 0.0]
            for _ in range(2000):
                inputs = controller_inputs(y, {"x_ref": 1e3 if speed else 0.0})
                start = time.perf_counter()
                u = ctrl.step(inputs)
                middle = time.perf_counter()
                inputs = plant_inputs(u, {})
                begin = time.perf_counter()
                y = plant.step(inputs, 1e-3)
                spent[0] += time.perf_counter() - begin
                spent[1] += middle - start
            return spent[0] / 2000 * 1e6, spent[1] / 2000 * 1e6
        runs = [go() for _ in range(repeat)]
        out["plant"][label] = statistics.median(r[0] for r in runs)
        out["controller"][label] = statistics.median(r[1] for r in runs)
    return out


def accuracy() -> dict:
    from verification.reference import closed_loop_errors
    out = {}
    for model in ("linear", "nonlinear"):
        gap, x = closed_loop_errors(model, 10.0, 1e-3)
        out[model] = {"gap_error_m": gap, "position_error_m": x}
    return out


def memory() -> dict:
    """Resident memory of our master for 15 s and 60 s of the feed move (fresh
    processes): peak, and the growth from just before to just after the run."""
    runs = {}
    for stop in (15.0, 60.0):
        runs[stop] = in_fresh_process(f"""
            import json, resource
            from cosim.master import simulate
            from cosim.scenario import load_scenario
            from cosim.system import PRODUCT_SYSTEM, load_system

            def rss_mb():
                for line in open("/proc/self/status"):
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1]) / 1024

            system, scenario = load_system(PRODUCT_SYSTEM), load_scenario("{SCENARIO}")
            # imports, caches, and a run long enough to load compiled code: the kernels,
            # the native steps (2,000 steps) and the compiled step loop (4,000)
            simulate(system, scenario, stop_time=4.0)
            before = rss_mb()
            r = simulate(system, scenario, stop_time={stop})
            after = rss_mb()
            print(json.dumps({{"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                              "run_growth_mb": after - before,
                              "data_mb": r.data.nbytes / 2**20, "rows": len(r.data)}}))
            """)
    return {"15 s": runs[15.0], "60 s": runs[60.0],
            "growth_beyond_data_mb": {k: v["run_growth_mb"] - v["data_mb"]
                                      for k, v in (("15 s", runs[15.0]), ("60 s", runs[60.0]))}}


def instantiation() -> dict:
    """instantiate + setupExperiment + initialization of each FMU, in a fresh process:
    the first instance (imports, the controller's design) and the next four (cached)."""
    out = {}
    for name in ("MaglevPlant", "MaglevController"):
        out[name] = in_fresh_process(f"""
            import json, time
            from cosim.fmu import Component
            times = []
            for k in range(5):
                start = time.perf_counter()
                c = Component("fmus/{name}.fmu", f"i{{k}}")
                c.instantiate()
                c.setup(0.0)
                c.exit_initialization()
                times.append(time.perf_counter() - start)
                c.terminate_and_free()
            print(json.dumps({{"first_ms": 1e3 * times[0],
                              "next_ms": 1e3 * sorted(times[1:])[len(times[1:]) // 2]}}))
            """)
    return out


def state_round_trip(repeat: int) -> dict:
    """fmi2GetFMUstate + fmi2SetFMUstate + one doStep of 1 ms of each FMU standing alone, in
    a fresh process after 20 steps: milliseconds per round, medians of ``repeat`` times 100
    rounds (what a host that rolls back each step pays)."""
    out = {}
    for name in ("MaglevPlant", "MaglevController"):
        out[name] = in_fresh_process(f"""
            import json, statistics, time
            from cosim.fmu import Component
            c = Component("fmus/{name}.fmu", "rolling back")
            c.instantiate()
            c.setup(0.0)
            c.exit_initialization()
            t, rounds = 0.0, []
            for _ in range(20):
                c.do_step(t, 1e-3)
                t += 1e-3
            for _ in range({repeat}):
                start = time.perf_counter()
                for _ in range(100):
                    state = c.get_state()
                    c.set_state(state)
                    c.free_state(state)
                    c.do_step(t, 1e-3)
                    t += 1e-3
                rounds.append((time.perf_counter() - start) / 100)
            c.terminate_and_free()
            print(json.dumps({{"ms": 1e3 * statistics.median(rounds)}}))
            """)
    return out


#: the pacer's run: 60 s of the 2 m move (the move, then the vehicle at rest)
PACED_STOP = 60.0


def paced_run(factor: float) -> dict:
    """One paced run of PACED_STOP s of the 2 m move in this process: the pacer's lag
    statistics (s), overruns, and the run's wall time."""
    import math

    from cosim.realtime import Pacer

    pacer = Pacer(factor)
    start = time.perf_counter()
    result = simulate(load_system(), load_scenario(SCENARIO), stop_time=PACED_STOP,
                      observers=[pacer], record=["plant.x"])
    wall = time.perf_counter() - start
    stats = pacer.stats()
    stats.update(wall_s=wall, status=result.status,
                 overrun_share=(stats["overruns"] / stats["paced_steps"]
                                if stats["paced_steps"] else math.nan))
    return stats


#: a factor is held if 99 % of the steps are at most this late (s): one frame of a
#: display at 100 Hz
HELD_LAG = 0.01


def pacer() -> dict:
    """The pacer at real time and at the highest factor this machine holds: first as fast
    as possible (the Python step loop a paced run takes), then 1x, then the largest of
    16, 12, 8, 6, 4, 2 below that speed whose lag p99 is at most HELD_LAG (one run each:
    60 s at 1x is a minute of wall time). The load average before each is kept: another
    busy process on the 2 cores shows in the lag."""
    fastest = paced_run(float("inf"))
    out = {"load average": os.getloadavg()[0], "as fast as possible": fastest,
           "1x": paced_run(1.0)}
    speed = PACED_STOP / fastest["wall_s"]
    for factor in (16, 12, 8, 6, 4, 2):
        if factor < speed:
            out[f"{factor}x"] = paced_run(float(factor))
            if out[f"{factor}x"]["lag_p99"] <= HELD_LAG:
                out["highest factor held"] = factor
                break
    return out


def pacer_rows(p: dict) -> list[str]:
    """The pacer's rows of the table."""
    rows = [f"| paced run, as fast as possible: 60 s of the 2 m move | "
            f"{p['as fast as possible']['wall_s']:.2f} s (real-time factor "
            f"{PACED_STOP / p['as fast as possible']['wall_s']:.1f}) | |"]
    for label in [k for k in p if k.endswith("x") and k[0].isdigit()]:
        r = p[label]
        rows.append(f"| paced run at {label}: lag p50 / p95 / p99 / max, overruns | "
                    f"{1e3 * r['lag_p50']:.2f} / {1e3 * r['lag_p95']:.2f} / "
                    f"{1e3 * r['lag_p99']:.2f} / {1e3 * r['lag_max']:.0f} ms, "
                    f"{r['overruns']} of {r['paced_steps']} steps ({100 * r['overrun_share']:.2f}"
                    f" %) | late steps caught up, not stretched |")
    rows.append(f"| paced run: highest factor held (lag p99 <= {1e3 * HELD_LAG:.0f} ms; load "
                f"average {p['load average']:.1f} before) | {p.get('highest factor held', 'none')}"
                f" | |")
    return rows


def cpu_times() -> list[int]:
    """The machine's CPU time counters (/proc/stat: user ... steal), jiffies."""
    return [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:9]]


def steal_share(before: list[int], after: list[int]) -> float:
    """The share of CPU time the hypervisor gave to others between two readings."""
    delta = [b - a for a, b in zip(before, after)]
    return delta[7] / max(sum(delta), 1)


def sweep_process(study: Path, option: list[str]) -> tuple[float, float, float]:
    """One whole `maglev sweep` process: wall seconds, CPU steal, and the runs' own wall
    seconds summed over the table (time inside the runs on the workers)."""
    import csv

    with tempfile.TemporaryDirectory() as folder:
        before, start = cpu_times(), time.perf_counter()
        subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(study), "--out", folder,
                        "--quiet", *option], check=True, cwd=ROOT, capture_output=True,
                       timeout=3600)
        wall = time.perf_counter() - start
        steal = steal_share(before, cpu_times())
        with open(Path(folder) / "runs.csv", newline="") as f:
            in_runs = sum(float(row["wall_seconds"]) for row in csv.DictReader(f))
    return wall, steal, in_runs


def two_runs_at_once(repeat: int) -> tuple[float, list[float], list[float]]:
    """What the machine gives to two busy processes: two `maglev run feed-2m` at once vs
    one (2 x one / two), with the times of each."""
    command = [sys.executable, "-m", "cosim.cli", "run", SCENARIO, "--quiet", "--no-plot"]
    one, two = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            subprocess.run([*command, "--out", folder], check=True, cwd=ROOT, capture_output=True)
            one.append(time.perf_counter() - start)
            start = time.perf_counter()
            pair = [subprocess.Popen([*command, "--out", f"{folder}/{k}"], cwd=ROOT,
                                     stdout=subprocess.DEVNULL) for k in (1, 2)]
            for p in pair:
                p.wait()
            two.append(time.perf_counter() - start)
    return 2 * statistics.median(one) / statistics.median(two), one, two


def sweeps(repeat: int) -> dict:
    """The 8-run study of the 2 m move and the same with 200 samples, each as whole `maglev
    sweep` processes: serial, 2 local workers (cluster start included) and a real `dask
    scheduler` with 2 `dask worker` processes on 127.0.0.1 (started before, kept between
    sweeps, as a cluster is), interleaved, next to the machine's ceiling (two `maglev run`
    at once vs one). Also, in this process, one short run with kept instances (fmi2Reset)
    vs new instances per run."""
    from cosim.fmu import KeptInstances
    from cosim.study import load_study
    from cosim.sweep import dask_processes, execute

    study = ROOT / "benchmarks" / "sweep-8.toml"
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as folder:
        big = Path(folder) / "sweep-200.toml"
        big.write_text(study.read_text().replace("samples = 8", "samples = 200")
                       .replace("8 runs", "200 runs"))
        one: list[float] = []
        two: list[float] = []
        with dask_processes(Path(folder)) as address:
            for _ in range(repeat):  # the ceiling, between the sweeps' passes
                _, a, b = two_runs_at_once(1)
                one, two = one + a, two + b
            for size, path in ((8, study), (200, big)):
                options = {"serial": ["--serial"], "2 workers": ["--workers", "2"],
                           "dask scheduler + 2 dask workers": ["--scheduler", address]}
                measured: dict[str, list[tuple[float, float, float]]] = {k: [] for k in options}
                for _ in range(repeat):
                    for label, option in options.items():
                        measured[label].append(sweep_process(path, option))
                    _, a, b = two_runs_at_once(1)
                    one, two = one + a, two + b
                for label, runs in measured.items():
                    out[f"maglev sweep, {size} x feed-2m, {label}"] = {
                        "wall_s": statistics.median(r[0] for r in runs),
                        "runs": [r[0] for r in runs],
                        "steal": statistics.median(r[1] for r in runs),
                        "in_runs_s": statistics.median(r[2] for r in runs)}
    out["speed-up of 2 workers"] = (out["maglev sweep, 8 x feed-2m, serial"]["wall_s"]
                                    / out["maglev sweep, 8 x feed-2m, 2 workers"]["wall_s"])
    ceiling = 2 * statistics.median(one) / statistics.median(two)
    out["two maglev runs at once vs one (the machine's parallel capacity)"] = ceiling
    out["one maglev run, two at once"] = {"one_s": one, "two_s": two}
    short = load_study(study)
    short = dataclasses.replace(short, scenario=load_scenario("z-step"), stop_time=0.2,
                                metrics=())
    system = load_system(PRODUCT_SYSTEM)
    runs = short.runs("bench")
    kept = KeptInstances()
    try:
        execute(system, short, runs[0], kept)  # imports, caches
        reuse, _ = median_time(lambda: [execute(system, short, r, kept) for r in runs], repeat)
    finally:
        kept.close()
    fresh, _ = median_time(lambda: [execute(system, short, r) for r in runs], repeat)
    out["per run of 0.2 s simulated: kept instances (fmi2Reset)"] = {"ms": 1e3 * reuse / len(runs)}
    out["per run of 0.2 s simulated: new instances"] = {"ms": 1e3 * fresh / len(runs)}
    return out


def efficiency_rows(w: dict) -> list[str]:
    """Each sweep's speed-up over serial as a share of the machine's ceiling, and where a
    parallel sweep's wall time goes: the runs themselves (their summed wall time over 2
    workers) and the rest (Python, imports, cluster, the FMUs' first load, scheduling, the
    last run's tail)."""
    ceiling = w["two maglev runs at once vs one (the machine's parallel capacity)"]
    rows = []
    for size in (8, 200):
        serial = w[f"maglev sweep, {size} x feed-2m, serial"]
        for label in ("2 workers", "dask scheduler + 2 dask workers"):
            r = w[f"maglev sweep, {size} x feed-2m, {label}"]
            speedup = serial["wall_s"] / r["wall_s"]
            in_runs = r["in_runs_s"] / 2
            rows.append(f"| sweep efficiency: {size} x feed-2m, {label} | {speedup:.2f} x serial "
                        f"= {100 * speedup / ceiling:.0f} % of the ceiling {ceiling:.2f}; of "
                        f"{r['wall_s']:.1f} s, runs {in_runs:.1f} s per worker (serial: "
                        f"{serial['in_runs_s']:.1f} s in runs of {serial['wall_s']:.1f} s), "
                        f"the rest {r['wall_s'] - in_runs:.1f} s | >= 90 % |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results.json")
    parser.add_argument("--only", nargs="+", metavar="STEP",
                        help="run only these steps (e.g. sweeps) and print their rows")
    args = parser.parse_args()
    r = args.repeat
    results: dict[str, Any] = {"machine": platform.platform(), "python": platform.python_version(),
                               "repeat": r, "scenario": SCENARIO}
    steps = [("whole process", lambda: whole_process(r)),
             ("ours, h = 1 ms", lambda: ours(1e-3, load_scenario(SCENARIO).stop_time, r)),
             ("ours, h = 1 ms, Jacobi", lambda: ours(1e-3, load_scenario(SCENARIO).stop_time, r,
                                                     "jacobi")),
             ("ours, h = 1 ms, Python step loop", lambda: ours(
                 1e-3, load_scenario(SCENARIO).stop_time, r, python_loop=True)),
             ("ours, h = 0.1 ms", lambda: ours(1e-4, FINE_STOP, r)),
             ("libcosim, h = 1 ms", lambda: libcosim(r)),
             ("fmpy simulate_ssp, h = 1 ms", lambda: fmpy_ssp(r)),
             ("pure Python twin, h = 1 ms", lambda: twin(r)),
             ("breakdown of ours, h = 1 ms", lambda: breakdown(r)),
             ("step costs (us)", lambda: step_costs(r)),
             ("plant accuracy vs solve_ivp", accuracy),
             ("memory", memory),
             ("instantiation", instantiation),
             ("FMU state round trip", lambda: state_round_trip(r)),
             ("sweeps", lambda: sweeps(r)),
             ("pacer", pacer)]
    if args.only:
        steps = [(name, fn) for name, fn in steps if name in args.only]
    for name, fn in steps:
        print(f"... {name}", file=sys.stderr, flush=True)
        results[name] = fn()
    if args.only:
        args.out.write_text(json.dumps(results, indent=2))
        if "sweeps" in results:
            print("\n".join(sweep_rows(results["sweeps"])))
        if "pacer" in results:
            print("\n".join(pacer_rows(results["pacer"])))
        print(f"\nsaved {args.out}")
        return
    ours_wall = results["ours, h = 1 ms"]["wall_per_simulated_s"]
    for other in ("libcosim, h = 1 ms", "fmpy simulate_ssp, h = 1 ms", "pure Python twin, h = 1 ms"):
        results[other]["ratio_to_ours"] = results[other]["wall_per_simulated_s"] / ours_wall
    args.out.write_text(json.dumps(results, indent=2))
    print(table(results))
    print(f"\nsaved {args.out}")


def table(results: dict) -> str:
    """The results as a Markdown table (the README's performance section)."""
    rows = ["| measurement | value | target |", "|---|---|---|"]
    simulated = results["ours, h = 1 ms"]["simulated_s"]
    whole = results["whole process"]
    for label, r in whole.items():
        rtf = "" if "fixed cost" in label else f" (real-time factor {simulated / r['wall_s']:.1f})"
        target = ("<= 0.5 s" if "fixed cost" in label else
                  "<= 0.9 s" if label == "maglev run feed-2m" else
                  "< 2 s (was 60-95 s of compile)" if "first run" in label else "")
        rows.append(f"| whole process: {label} | {r['wall_s']:.2f} s{rtf} | {target} |")
    ours_process = whole["maglev run feed-2m --no-plot"]["wall_s"]
    libcosim_process = whole["libcosim (python -m cosim.other_masters libcosim feed-2m)"]["wall_s"]
    rows.append(f"| whole process: libcosim / ours (--no-plot) | "
                f"{libcosim_process / ours_process:.2f} | >= 5 |")
    rows.append(f"| whole process: simulate_ssp / ours (--no-plot) | "
                f"{whole[FMPY_PROCESS]['wall_s'] / ours_process:.2f} | >= 3 |")

    def run_row(name: str, target: str = "") -> None:
        r = results[name]
        extra = f", {r['ratio_to_ours']:.2f} x ours" if "ratio_to_ours" in r else ""
        rtf = r["simulated_s"] / r["wall_s"]
        rows.append(f"| {name}: wall s per simulated s | {r['wall_per_simulated_s']:.3f} "
                    f"(real-time factor {rtf:.1f}{extra}) | {target} |")

    run_row("ours, h = 1 ms", ">= 20 x real time")
    run_row("ours, h = 1 ms, Jacobi")
    run_row("ours, h = 1 ms, Python step loop")
    compiled, python = (results[k]["wall_s"] for k in ("ours, h = 1 ms",
                                                       "ours, h = 1 ms, Python step loop"))
    rows.append(f"| in-process: Python step loop / compiled step loop | {python / compiled:.2f} "
                f"| |")
    run_row("ours, h = 0.1 ms")
    run_row("libcosim, h = 1 ms", "ours >= 5 x faster")
    run_row("fmpy simulate_ssp, h = 1 ms", "ours not slower")
    run_row("pure Python twin, h = 1 ms", "cost floor of the models")
    b = results["breakdown of ours, h = 1 ms"]
    steps = round(b["simulated_s"] / 1e-3)
    for part, share in b["share"].items():
        target = "< 20 %" if part.startswith("master") else ""
        rows.append(f"| breakdown: {part} | {1e6 * b['seconds'][part] / steps:.0f} us per "
                    f"macro step, {100 * share:.1f} % ({b['seconds'][part]:.2f} s of "
                    f"{b['wall_s']:.2f} s) | {target} |")
    rows.append(f"| breakdown: all (Python step loop) | {1e6 * b['wall_s'] / steps:.0f} us per "
                f"macro step | |")
    ours_us = 1e6 * results["ours, h = 1 ms"]["wall_per_simulated_s"] * 1e-3
    rows.append(f"| compiled step loop: all | {ours_us:.0f} us per macro step (its calls cannot "
                f"be timed one by one) | <= 40 us |")
    for label, us in results["step costs (us)"]["plant"].items():
        rows.append(f"| Plant.step at dt = 1 ms, {label} | {us:.0f} us | tens of us |")
    for label, us in results["step costs (us)"]["controller"].items():
        rows.append(f"| Controller.step (a sample), {label} | {us:.0f} us | |")
    for model, acc in results["plant accuracy vs solve_ivp"].items():
        rows.append(f"| plant vs solve_ivp (rtol 1e-10), {model}, 10 m/s, 0.2 s: gap / x error | "
                    f"{acc['gap_error_m']:.1e} m / {acc['position_error_m']:.1e} m | "
                    f"<= 1e-7 m / <= 1e-6 m |")
    m = results["memory"]
    rows.append(f"| peak RSS, 60 s simulated (15 s) | {m['60 s']['peak_rss_mb']:.0f} MB "
                f"({m['15 s']['peak_rss_mb']:.0f} MB) | |")
    for label in ("15 s", "60 s"):
        rows.append(f"| RSS growth over a {label} run beyond its recorded data "
                    f"({m[label]['data_mb']:.1f} MB) | {m['growth_beyond_data_mb'][label]:.1f} MB"
                    f" | ~0, not growing with run length |")
    for name, t in results["instantiation"].items():
        target = "< 200 ms / < 50 ms" if name == "MaglevController" else ""
        rows.append(f"| {name}: instantiate + initialize, first / next instances in a process | "
                    f"{t['first_ms']:.0f} ms / {t['next_ms']:.0f} ms | {target} |")
    for name, t in results["FMU state round trip"].items():
        rows.append(f"| {name}: get + set FMU state + one doStep | {t['ms']:.1f} ms | |")
    rows += sweep_rows(results["sweeps"])
    rows += pacer_rows(results["pacer"])
    return "\n".join(rows)


def sweep_rows(w: dict) -> list[str]:
    """The sweeps' rows of the table."""
    rows = []
    for label, value in w.items():
        if label.startswith("maglev sweep"):
            rows.append(f"| whole process: {label} | {value['wall_s']:.1f} s (CPU steal "
                        f"{100 * value['steal']:.0f} %) | |")
        elif label.startswith("per run"):
            rows.append(f"| sweep, {label} | {value['ms']:.0f} ms | |")
    rows.append(f"| sweep: speed-up of 2 workers over serial (2 cores) | "
                f"{w['speed-up of 2 workers']:.2f} | >= 1.7 |")
    capacity = "two maglev runs at once vs one (the machine's parallel capacity)"
    rows.append(f"| {capacity} | {w[capacity]:.2f} | 2 on two free cores |")
    return rows + efficiency_rows(w)


if __name__ == "__main__":
    main()
