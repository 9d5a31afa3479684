"""Process exits with an FMU loaded: `python tests/fmus/exits.py [--n 500] [--jobs 2]`.

Each run is a fresh process that instantiates one FMU, initializes it, takes 20 steps,
terminates, frees it and exits: half the runs from fmpy (a Python host), half from
cosim_host.c (a C host, compiled here with `cc`, started with an empty environment: the
FMU finds its Python by itself). Counts exits by return code; a negative code is a
signal (a crash). pythonfmu's own binary crashed in about 3 % of such exits.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import zipfile
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FMUS = {"MaglevPlant": ROOT / "fmus" / "MaglevPlant.fmu",
        "MaglevController": ROOT / "fmus" / "MaglevController.fmu"}
PYTHON_HOST = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
slave = FMU2Slave(guid=md.guid, unzipDirectory=sys.argv[2],
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="exit")
slave.instantiate()
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
for k in range(20):
    slave.doStep(k * 1e-3, 1e-3)
slave.terminate()
slave.freeInstance()
"""


def build_host(folder: Path) -> Path:
    host = folder / "cosim_host"
    subprocess.run(["cc", "-O2", "-o", str(host),
                    str(Path(__file__).with_name("cosim_host.c")), "-ldl"], check=True)
    return host


def host_plan(fmu: Path, folder: Path, name: str) -> Path:
    """Unpack the FMU; a plan for the C host: this FMU alone, 20 steps of 1 ms."""
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    guid = re.search(r'guid="([^"]*)"', (folder / "modelDescription.xml").read_text()).group(1)
    plan = folder / "plan.txt"
    plan.write_text(f"fmu 0 {folder} {name} {guid}\nsteps 20 0.001\n")
    return plan


def run_exits(n: int, jobs: int = 2, names: tuple[str, ...] = tuple(FMUS)) -> dict:
    """{fmu: {host: Counter(return code)}} for n exits per FMU, half per host."""
    with tempfile.TemporaryDirectory() as tmp:
        host = build_host(Path(tmp))
        commands = []
        for name in names:
            folder = Path(tmp) / name
            plan = host_plan(FMUS[name], folder, name)
            for k in range(n):
                if k % 2:
                    commands.append((name, "c", [str(host), str(plan)],
                                     {"EXIT_RUN": "y" * (k % 97)}))
                else:
                    commands.append((name, "python", [sys.executable, "-c", PYTHON_HOST,
                                                      str(FMUS[name]), str(folder)],
                                     {**os.environ, "EXIT_RUN": "x" * (k % 97)}))

        def one(command: tuple) -> tuple[str, str, int]:
            name, kind, argv, env = command
            done = subprocess.run(argv, env=env, capture_output=True, timeout=120)
            return name, kind, done.returncode

        counts: dict[str, dict[str, Counter]] = {}
        with ThreadPoolExecutor(jobs) as pool:
            for name, kind, code in pool.map(one, commands):
                counts.setdefault(name, {}).setdefault(kind, Counter())[code] += 1
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="exits per FMU")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    counts = run_exits(args.n, args.jobs)
    bad = 0
    for name, hosts in counts.items():
        for kind, codes in hosts.items():
            failed = sum(c for code, c in codes.items() if code != 0)
            bad += failed
            print(f"{name:18s} {kind:7s} exits {sum(codes.values()):4d}  not clean {failed:3d}  "
                  f"return codes {dict(codes)}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
