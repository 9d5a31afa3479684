"""Save every scenario's whole recorded output, or compare two saves bit for bit.

    python benchmarks/bitwise.py save BEFORE.npz    # on the old code (its FMUs built)
    python benchmarks/bitwise.py save AFTER.npz     # on the new code
    python benchmarks/bitwise.py compare BEFORE.npz AFTER.npz

A change that must not change results (a refactor, a faster path) is checked this way:
each scenario of cosim/scenarios runs under our master with the FMUs of cosim/system,
and feed-2m also with the Jacobi algorithm. `compare` exits 1 if any run differs in any
bit of any recorded value (NaN equal to NaN), or in its shape.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.master import simulate  # noqa: E402
from cosim.scenario import list_scenarios, load_scenario  # noqa: E402
from cosim.system import PRODUCT_SYSTEM, load_system  # noqa: E402


def save(path: Path) -> None:
    system, runs = load_system(PRODUCT_SYSTEM), {}
    for name, _ in list_scenarios():
        scenario = load_scenario(name)
        runs[name] = simulate(system, scenario).data
        if name == "feed-2m":
            runs[f"{name}-jacobi"] = simulate(system, scenario, algorithm="jacobi").data
        print(f"{name}: {runs[name].shape[0]} rows", flush=True)
    np.savez(path, **runs)


def compare(before: Path, after: Path) -> int:
    a, b = np.load(before), np.load(after)
    different = 0
    for name in sorted(set(a.files) | set(b.files)):
        same = (name in a.files and name in b.files and a[name].shape == b[name].shape
                and np.array_equal(a[name], b[name], equal_nan=True))
        different += not same
        print(f"{name:28s} {'bitwise equal' if same else 'DIFFERENT'}")
    return 1 if different else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("save").add_argument("out", type=Path)
    compared = commands.add_parser("compare")
    compared.add_argument("before", type=Path)
    compared.add_argument("after", type=Path)
    args = parser.parse_args()
    if args.command == "save":
        save(args.out)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
