"""`maglev`: run scenarios, list them, validate FMUs and system, plot results.

Exit codes: 0 success; 1 an FMU (or Ctrl-C) stopped the run (partial results written
and flagged); 2 bad input (unknown scenario, bad file, bad option), with one line on
stderr and nothing written.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

from .master import ConfigurationError, simulate
from .scenario import ALGORITHMS, ScenarioError, list_scenarios, load_scenario
from .system import PRODUCT_SYSTEM, SystemFileError, load_system

EXIT_OK, EXIT_FMU_FAILED, EXIT_BAD_INPUT = 0, 1, 2
RESULTS = Path("results")


class BadInput(Exception):
    """Reported as one line on stderr with exit code 2."""


def _progress(quiet: bool) -> Any:
    """A tqdm wrapper for the step loop: shown after a second, only on a terminal."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    def wrap(n: int) -> Iterator[int]:
        return iter(tqdm(range(n), delay=1.0, unit="step", mininterval=0.5, leave=False,
                         file=sys.stderr))
    return wrap


def _parse_params(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or not name.strip() or "." not in name:
            raise BadInput(f"--param {item!r}: expected component.name=value")
        out[name.strip()] = value.strip()
    return out


def cmd_run(args: argparse.Namespace) -> int:
    from .plot import plot_result
    from .results import load_result, write_result

    scenario = load_scenario(args.scenario)
    system = load_system(args.system or scenario.system or PRODUCT_SYSTEM)
    result = simulate(system, scenario, overrides=_parse_params(args.param), step=args.step,
                      stop_time=args.stop, algorithm=args.algorithm,
                      progress=_progress(args.quiet))
    out = Path(args.out) if args.out else RESULTS / scenario.name
    paths = write_result(result, out, scenario.name)
    lines = [f"result  {paths['csv']}", f"meta    {paths['json']}"]
    variables = [v for v in scenario.plot
                 if all(n in result.names for n in (v if isinstance(v, list) else [v]))]
    if variables and len(result.data) > 1:
        png = plot_result(load_result(paths["csv"]), variables, out / f"{scenario.name}.png",
                          title=scenario.description)
        lines.append(f"plot    {png}")
    print("\n".join(lines))
    if not result.completed:
        print(f"maglev: run stopped at t={result.metadata['reached_time']} s "
              f"({result.status}): {result.message}", file=sys.stderr)
        return EXIT_FMU_FAILED
    return EXIT_OK


def cmd_list(args: argparse.Namespace) -> int:
    for name, description in list_scenarios():
        print(f"{name:24s} {description}")
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    from .fmu import Component
    from .system import check_connections

    system = load_system(args.system or PRODUCT_SYSTEM)
    components = {}
    try:
        for spec in system.components:
            if not spec.source.is_file():
                raise BadInput(f"component {spec.name}: no FMU at {spec.source} (run `make fmus`)")
            problems = validate_fmu(str(spec.source))
            if problems:
                raise BadInput(f"{spec.source.name}: " + "; ".join(problems))
            components[spec.name] = Component(spec.source, spec.name)
            print(f"ok  {spec.name}: {spec.source.name} validates")
        check_connections(system, components)
    finally:
        for c in components.values():
            c.terminate_and_free()
    print(f"ok  {system.path}: {len(system.connections)} connections between "
          f"{len(components)} components fit")
    return EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    from .plot import plot_result
    from .results import load_result

    try:
        result = load_result(args.result)
    except (OSError, ValueError) as error:
        raise BadInput(str(error)) from None
    variables = args.variables or result.metadata.get("plot") or [
        n for n in result.names[1:5]]
    try:
        png = plot_result(result, variables, Path(args.out or Path(args.result).with_suffix(".png")))
    except KeyError as error:
        raise BadInput(str(error.args[0])) from None
    print(f"plot    {png}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from .report import make_report

    return make_report(Path(args.out), quiet=args.quiet)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="maglev", description="Co-simulation of the maglev "
                                "conveyor vehicle (plant and controller FMUs on an SSP system)")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario")
    run.add_argument("scenario", help="scenario name (see `maglev list`) or .toml path")
    run.add_argument("--param", action="append", default=[], metavar="COMP.NAME=VALUE",
                     help="override a parameter or input start value (repeatable)")
    run.add_argument("--step", type=float, help="communication step, s")
    run.add_argument("--stop", type=float, help="stop time, s")
    run.add_argument("--algorithm", choices=ALGORITHMS)
    run.add_argument("--system", help="system folder, .ssd or .ssp (default: the product's)")
    run.add_argument("--out", help="output folder (default results/SCENARIO)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)
    sub.add_parser("list", help="list the scenarios").set_defaults(func=cmd_list)
    val = sub.add_parser("validate", help="validate the FMUs and the system file")
    val.add_argument("--system", help="system folder, .ssd or .ssp")
    val.set_defaults(func=cmd_validate)
    plot = sub.add_parser("plot", help="plot a result CSV")
    plot.add_argument("result")
    plot.add_argument("--variables", nargs="+")
    plot.add_argument("--out", help="PNG path")
    plot.set_defaults(func=cmd_plot)
    report = sub.add_parser("report", help="run the paper's experiments and write a report")
    report.add_argument("--out", default="report")
    report.add_argument("--quiet", action="store_true")
    report.set_defaults(func=cmd_report)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="maglev: %(message)s")
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (BadInput, ScenarioError, SystemFileError, ConfigurationError) as error:
        print(f"maglev: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
