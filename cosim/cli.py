"""`maglev`: run scenarios, sweep studies, list them, validate FMUs and system, plot results.

Exit codes: 0 success; 1 an FMU stopped the run (partial results written and flagged), no
run of a sweep completed, or the FMUs could not be built; 2 bad input (unknown scenario,
bad file, bad option, unknown variable to plot or record, a value the model descriptions
refuse (its type, range or choices; the controller's Ts against the step), a study that
does not fit the system, a design over `--max-runs`, a table of another study in a sweep's `--out` or
another sweep writing into it, an `--out` folder that cannot be written), with one line on
stderr and nothing written; 3 could not write (a full disk while a result or a sweep's
table was written: one line saying what was kept); 130 Ctrl-C; 141 the reader of the
output went away (`maglev list | head -1`).

`run` checks everything it can (options, files, the `--out` folder, the variables to set,
plot and record) before any FMU is instantiated. A completed run writes
`STEM.csv`, `STEM.json` and `STEM.png` into the output folder, replacing the previous ones
(and any `STEM.partial.*`) only once all of them are written. A run that stops early (an
FMU fails, Ctrl-C) never replaces a complete result: its rows go to `STEM.partial.csv` and
`STEM.partial.json` (status, `"partial": true`; and `STEM.partial.png` after an FMU
failure) beside it.

Ctrl-C at any moment exits with 130 and no traceback. Before the FMUs are loaded nothing
is written; from then on the rows so far (none, during instantiation) are written to
`STEM.partial.*` with status "interrupted", also when Ctrl-C comes while the result is
being written or plotted. A second Ctrl-C while the FMUs run stops at once; one while the
partial result is written leaves nothing of this run.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import logging
import math
import os
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, NoReturn, Sequence

# only light imports here: numpy, fmpy and matplotlib load inside main(), where Ctrl-C is
# handled
from .errors import CosimError, MissingDependency, UsageError, require
from .scenario import ALGORITHMS, Scenario, list_scenarios, load_scenario

if TYPE_CHECKING:
    from .master import RunResult
    from .plot_worker import PlotWorker

EXIT_OK, EXIT_FMU_FAILED, EXIT_BAD_INPUT, EXIT_CANNOT_WRITE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a closed pipe
RESULTS = Path("results")
EXITS = """exit codes:
  0    success
  1    an FMU stopped the run (partial results kept), no run of a sweep completed, or
       the FMUs could not be built (the line says why)
  2    bad input, or another sweep writing into --out: one line on stderr, nothing
       written
  3    could not write (a full disk): one line saying what was kept
  130  Ctrl-C
  141  the reader of the output went away"""


#: the words of the Python API in shared messages, and the command line's for them
CLI_WORDING = (("(max_runs)", "(--max-runs)"), ("resume=True", "--resume"),
               ("another out folder", "another --out"))


def cli_wording(message: str) -> str:
    """A message of the Python API in the command line's words (its options)."""
    for api, cli in CLI_WORDING:
        message = message.replace(api, cli)
    return message


class BadInput(UsageError):
    """Reported as one line on stderr with exit code 2."""


class CannotWrite(CosimError):
    """A result could not be written (a full disk): one line on stderr, exit code 3."""


class Interrupted(Exception):
    """Ctrl-C: reported as one line on stderr with exit code 130."""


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
    from .api import check_built
    from .results import ResultFolderError, check_folder
    from .system import PRODUCT_SYSTEM, load_system

    scenario = _with_options(load_scenario(args.scenario), args)
    system = load_system(args.system or scenario.system or PRODUCT_SYSTEM)
    check_built(system)
    overrides = _parse_params(args.param)
    out = Path(args.out) if args.out else RESULTS / scenario.name
    try:
        check_folder(out)
    except ResultFolderError as error:
        raise BadInput(f"--out {error}") from None
    if not args.no_plot and scenario.plot and importlib.util.find_spec("matplotlib") is None:
        print("maglev: no plot: matplotlib is not installed (pip install "
              "'maglev-cosim[plot]'; --no-plot skips the plot without this line)",
              file=sys.stderr)
        args.no_plot = True
    worker: PlotWorker | None = None
    if not args.no_plot and scenario.plot:
        from .plot_worker import PlotWorker

        worker = PlotWorker()  # imports matplotlib on another core while the run goes on
    try:
        result, paths = _save(_simulate(args, system, scenario, overrides), out, scenario,
                              plot=not args.no_plot, worker=worker, data_format=args.format)
    finally:
        if worker is not None:
            _close_quietly(worker)
    print("\n".join(f"{label:8s}{paths[kind]}" for kind, label in
                    ((args.format, "result"), ("json", "meta"), ("png", "plot")) if kind in paths))
    if "pacing" in result.metadata:
        print(_pacing_line(result.metadata["pacing"]))
    at = result.metadata.get("reached_time")
    where = f"at t={at:.9g} s" if at is not None else "before the first communication point"
    if result.status == "interrupted":
        print(f"maglev: {result.message} ({where.replace('at t=', 'reached t=')}); the rows "
              f"so far are in {paths[args.format]}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not result.completed:
        print(f"maglev: run stopped {where} ({result.status}): {result.message}",
              file=sys.stderr)
        return EXIT_FMU_FAILED
    return EXIT_OK


def _pacing_line(pacing: dict[str, Any]) -> str:
    """The pacing in one line: "paced   FACTORx real time: lag p50 ... ms, p99 ... ms, max
    ... ms; N of M steps late by more than a step"."""
    if not pacing["paced_steps"]:
        return "paced   as fast as possible"
    ms = {key: pacing[key] * 1e3 for key in ("lag_p50", "lag_p99", "lag_max")}
    return (f"paced   {pacing['factor']:g}x real time: lag p50 {ms['lag_p50']:.3g} ms, p99 "
            f"{ms['lag_p99']:.3g} ms, max {ms['lag_max']:.3g} ms; {pacing['overruns']} of "
            f"{pacing['paced_steps']} steps late by more than a step")


def _factor(text: str) -> float:
    """--real-time's factor: a number > 0, or inf."""
    from .realtime import checked_factor

    try:
        return checked_factor(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a real-time factor (a number > 0, "
                                         f"or inf)") from None


def _with_options(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario with the run's input file, parameter file, plot and record lists."""
    scenario = scenario.with_files(args.input_file, args.parameters)
    names: dict[str, Any] = {}
    for key in ("plot", "record"):
        given = [name.strip() for item in getattr(args, key) for name in item.split(",")]
        if any(given):
            names[key] = tuple(dict.fromkeys(name for name in given if name))
    plot = names.get("plot", scenario.plot)
    if "record" in names:
        flat = [n for entry in plot
                for n in (entry if isinstance(entry, (list, tuple)) else [entry])]
        names["record"] += tuple(n for n in flat if n not in names["record"])
    return dataclasses.replace(scenario, **names)


def _close_quietly(worker: PlotWorker) -> None:
    """End the plot worker with Ctrl-C held: the result is written (or the error on its
    way), so a Ctrl-C now, such as the second of two after a run was interrupted, changes
    nothing and must not hide the run's own message."""
    from .interrupts import held_interrupts

    with held_interrupts() as interrupt:
        interrupt.escalate = False
        worker.close()


def _simulate(args: argparse.Namespace, system: Any, scenario: Scenario,
              overrides: dict[str, str]) -> RunResult:
    """The run, with Ctrl-C held while it lasts (a Ctrl-C makes it "interrupted")."""
    from .interrupts import held_interrupts
    from .master import simulate

    result: RunResult | None = None
    late = False
    pacer = None
    if args.real_time is not None:
        from .realtime import Pacer

        pacer = Pacer(args.real_time)
    try:
        with held_interrupts() as interrupt:
            result = simulate(system, scenario, overrides=overrides, step=args.step,
                              stop_time=args.stop, algorithm=args.algorithm,
                              plot=[] if args.no_plot else list(scenario.plot),
                              output_interval=args.output_interval,
                              progress=_progress(args.quiet),
                              observers=[] if pacer is None else [pacer])
    except KeyboardInterrupt:  # pending as the holding ended
        if result is None:
            raise
        late = True
    if pacer is not None:
        from .realtime import pacing_metadata

        result.metadata["pacing"] = pacing_metadata(pacer)
    if (late or interrupt.requested) and result.status != "interrupted":
        result = result.interrupted("interrupted by the user after the last step")
    return result


def _plotter(result: RunResult, scenario: Scenario, worker: PlotWorker | None = None
             ) -> Callable[[Path], Any] | None:
    """What writes the PNG of the scenario's variables, if there is one to draw: the
    `plot_worker.PlotWorker` if one is given and can (it starts drawing at once), else
    this process."""
    if not scenario.plot or len(result.data) < 2 or result.status == "interrupted":
        return None
    drawing = worker is not None and worker.start(result.data, list(result.names),
                                                  list(result.units), list(scenario.plot),
                                                  scenario.description)

    def plot(path: Path) -> None:
        if drawing and worker is not None and worker.finish(path):
            return
        from .plot import plot_result
        from .results import as_loaded

        plot_result(as_loaded(result), list(scenario.plot), path, title=scenario.description)
    return plot


def _save(result: RunResult, out: Path, scenario: Scenario, plot: bool = True,
          worker: PlotWorker | None = None, data_format: str = "csv"
          ) -> tuple[RunResult, dict[str, Path]]:
    """Write the result (and its plot) as ``data_format``; Ctrl-C meanwhile writes it as
    interrupted."""
    from .results import write_result

    try:
        try:
            plotter = _plotter(result, scenario, worker) if plot else None
            return result, write_result(result, out, scenario.name, plotter, data_format)
        except KeyboardInterrupt:
            result = result.interrupted("interrupted by the user while the result was written")
        try:
            return result, write_result(result, out, scenario.name, data_format=data_format)
        except KeyboardInterrupt:
            raise Interrupted("interrupted again while the partial result was written; "
                              "nothing of this run was written") from None
    except OSError as error:
        raise CannotWrite(f"cannot write the result into {out}: {error}") from None


def cmd_list(args: argparse.Namespace) -> int:
    from .study import list_studies

    for name, description in list_scenarios():
        print(f"{name:24s} {description}")
    studies = list_studies()
    if studies:
        print("\nstudies (maglev sweep):")
    for name, description in studies:
        print(f"{name:24s} {description}")
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    from .api import check_built
    from .fmu import Component
    from .system import PRODUCT_SYSTEM, check_connections, load_system

    system = load_system(args.system or PRODUCT_SYSTEM)
    check_built(system)
    components = {}
    try:
        for spec in system.components:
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
    from .results import load_result

    result = load_result(args.result)
    require("matplotlib", "maglev plot", "plot")
    from .plot import plot_result

    variables = args.variables or result.metadata.get("plot") or [
        n for n in result.names[1:5]]
    try:
        png = plot_result(result, variables, Path(args.out or Path(args.result).with_suffix(".png")))
    except KeyError as error:
        from .catalog import did_you_mean

        missing = [n for v in variables for n in (v if isinstance(v, list) else [v])
                   if n not in result.names]
        raise BadInput(str(error.args[0]) + "".join(did_you_mean(n, result.names[1:])
                                                    for n in missing)) from None
    print(f"plot    {png}")
    return EXIT_OK


def cmd_info(args: argparse.Namespace) -> int:
    from .api import check_built
    from .catalog import catalog, did_you_mean, table
    from .system import PRODUCT_SYSTEM, load_system

    system = load_system(args.system or PRODUCT_SYSTEM)
    check_built(system)
    sources = {spec.name: spec.source for spec in system.components}
    component, text = args.component, args.filter
    if component not in sources and component is not None and not text:
        component, text = None, component  # `maglev info mass`: a filter of every component
    rows = catalog(sources, component, text)
    if not rows:
        known = [*sources, *(e.name for e in catalog(sources))]
        raise BadInput(f"no variable of {component or 'the system'} matches {text!r}"
                       f"{did_you_mean(text, known)}")
    print("\n".join(table(rows)))
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    require("matplotlib", "maglev report", "plot")
    from .report import make_report, run_experiment

    def runner(name: str, model: str) -> RunResult:
        result = run_experiment(name, model)
        if result.status == "interrupted":  # Ctrl-C stops the report, not one experiment
            raise KeyboardInterrupt
        return result
    return make_report(Path(args.out), quiet=args.quiet, runner=runner)


def cmd_sweep(args: argparse.Namespace) -> int:
    from .results import ResultFolderError, check_folder
    from .study import MAX_RUNS, load_study

    require("distributed", "maglev sweep", "sweep", package="dask")
    from .sweep import SweepWriteError, summary_lines, sweep

    max_runs = MAX_RUNS if args.max_runs is None else args.max_runs
    if max_runs < 1:
        raise BadInput(f"--max-runs must be >= 1, got {max_runs}")
    study = load_study(args.study, max_runs=max_runs)
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler and (args.workers or args.serial):
        raise BadInput("--scheduler uses the cluster's workers; drop --workers/--serial")
    out = Path(args.out) if args.out else RESULTS / "sweeps" / study.name
    try:
        check_folder(out)
    except ResultFolderError as error:
        raise BadInput(f"--out {error}") from None
    try:
        summary = sweep(study, out, workers=args.workers, scheduler=args.scheduler,
                        serial=args.serial, resume=args.resume, keep_series=args.keep_series,
                        system_path=args.system, progress=not args.quiet)
    except SweepWriteError as error:
        raise CannotWrite(str(error)) from None
    print("\n".join(summary_lines(study, summary)))
    print(f"table   {out / 'runs.csv'}\nmeta    {out / 'study.json'}")
    if summary.interrupted:
        print(f"maglev: sweep interrupted; the table keeps the {summary.ran} run(s) finished "
              f"now; `maglev sweep {args.study} --out {out} --resume` runs the rest",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if (out / "summary.png").is_file():
        print(f"plot    {out / 'summary.png'}")
    if summary.rows and all(r["status"] != "completed" for r in summary.rows):
        print("maglev: no run of the sweep completed (the table's messages say why)",
              file=sys.stderr)
        return EXIT_FMU_FAILED
    return EXIT_OK


def cmd_live(args: argparse.Namespace) -> int:
    from .results import ResultFolderError, check_folder

    require("bokeh", "maglev live", "live")
    from .live import serve
    from .realtime import LiveSession

    scenario = load_scenario(args.scenario)
    overrides = _parse_params(args.param)
    out = Path(args.out) if args.out else RESULTS / "live" / scenario.name
    try:
        check_folder(out)
    except ResultFolderError as error:
        raise BadInput(f"--out {error}") from None
    if args.stop_time is not None and not args.stop_time > 0:
        raise BadInput(f"--stop-time must be > 0, got {args.stop_time}")

    def new_session() -> LiveSession:
        return LiveSession(scenario, system=args.system, parameters=overrides,
                           factor=args.factor or 1.0, stop_time=args.stop_time)
    sessions = [new_session()]  # checks the values: bad input exits 2 before any server
    try:
        outcomes = serve(lambda: sessions.pop() if sessions else new_session(), out,
                         host=args.host, port=args.port, open_browser=not args.no_browser,
                         announce=lambda url: print(f"live    {url}", flush=True))
    except OSError as error:
        raise CannotWrite(f"cannot write the live result into {out}: {error}") from None
    for outcome in outcomes:
        print("\n".join(f"{kind:8s}{path}" for kind, path in outcome.paths.items()))
    result = outcomes[-1].result
    if result.status == "interrupted":
        print(f"maglev: {result.message}; the rows so far are in {outcomes[-1].folder}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if result.status in ("discard", "error", "fatal"):
        print(f"maglev: run stopped ({result.status}): {result.message}", file=sys.stderr)
        return EXIT_FMU_FAILED
    return EXIT_OK


def cmd_fmu_env(args: argparse.Namespace) -> int:
    from .fmu_env import exports

    try:
        print(exports(), end="")
    except FileNotFoundError as error:
        raise BadInput(str(error)) from None
    return EXIT_OK


def cmd_build_fmus(args: argparse.Namespace) -> int:
    from maglev_fmus.build_fmu import main as build

    build(["--out", args.out])
    return EXIT_OK


def cmd_margins(args: argparse.Namespace) -> int:
    from .api import scenario_and_system
    from .loop_analysis import analyse, write
    from .results import ResultFolderError, check_folder

    scenario, system = scenario_and_system(args.scenario, args.system)
    out = Path(args.out) if args.out else RESULTS / "margins" / scenario.name
    try:
        check_folder(out)
    except ResultFolderError as error:
        raise BadInput(f"--out {error}") from None
    if not args.no_plot:
        require("matplotlib", "maglev margins' plots (--no-plot: none)", "plot")
    analysis = analyse(scenario, loops=args.loop or None, loop_file=args.loops,
                       parameters=_parse_params(args.param), system=system,
                       linearity=args.linearity)
    paths = write(analysis, out)
    if not args.no_plot and analysis.loops:
        from .loop_plots import figures

        paths += figures(analysis, out)
    print(_margin_table(analysis.table()))
    print("\n".join(f"{path.suffix[1:]:8s}{path}" for path in paths))
    for row in analysis.table():
        if row["checks"]:
            print(f"maglev: loop {row['loop']} may not be linear: {row['checks']} (lower its "
                  f"amplitude in the loop file)", file=sys.stderr)
    if not analysis.completed:
        print(f"maglev: {analysis.message}", file=sys.stderr)
        return EXIT_INTERRUPTED if analysis.status == "interrupted" else EXIT_FMU_FAILED
    return EXIT_OK


def _margin_table(rows: list[dict[str, Any]]) -> str:
    """Measured and predicted margins per loop, a line each ("-": no such crossing, or
    no design model)."""
    columns = (("crossover_hz", 1.0, 13), ("phase_margin_deg", 1.0, 17),
               ("lower_gain_margin_db", 1.0, 7), ("upper_gain_margin_db", 1.0, 24),
               ("delay_margin_s", 1e3, 16), ("modulus_margin", 1.0, 0))
    lines = ["loop     source    crossover Hz  phase margin deg  gain margins dB (lower, "
             "upper)  delay margin ms  modulus margin"]
    for row in rows:
        for source in ("measured", "predicted"):
            values = [float(row[f"{source}_{key}"]) * scale for key, scale, _ in columns]
            if source == "predicted" and all(math.isnan(v) for v in values):
                continue
            cells = ["-" if math.isnan(v) else f"{v:.3g}" for v in values]
            lines.append(f"{row['loop'] if source == 'measured' else '':8s} {source:9s} "
                         + " ".join(f"{c:{w}s}" for c, (_, _, w) in zip(cells, columns)))
    return "\n".join(line.rstrip() for line in lines)


def add_margins(sub: Any) -> None:
    """The ``margins`` command's arguments."""
    mg = sub.add_parser("margins", help="measure each loop's frequency response and "
                        "stability margins through the co-simulation", epilog=EXITS,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    mg.add_argument("scenario", nargs="?", default="hover",
                    help="scenario whose end is the operating point (default: hover)")
    mg.add_argument("--loop", action="append", default=[], metavar="NAME",
                    help="a loop of the loop file (repeatable; default: all)")
    mg.add_argument("--loops", metavar="FILE", help="loop file (default: loops.toml beside "
                    "the system file, else the product's)")
    mg.add_argument("--linearity", action="store_true",
                    help="measure each loop again at half the amplitude and compare")
    mg.add_argument("--param", action="append", default=[], metavar="COMP.NAME=VALUE",
                    help="override a parameter or input start value (repeatable)")
    mg.add_argument("--system", help="system folder, .ssd or .ssp (default: the scenario's)")
    mg.add_argument("--out", help="output folder (default results/margins/SCENARIO)")
    mg.add_argument("--no-plot", action="store_true", help="write no figures")
    mg.set_defaults(func=cmd_margins)


def cmd_design(args: argparse.Namespace) -> int:
    """`maglev design`: the loop analysis of the levitation design (`cosim.design`)."""
    from .design import checked_parameters, design_loops, export, export_path, scenario_values
    from .design import table_lines

    out = export_path(args.out) if args.out else None  # a bad suffix: before any design
    values: dict[str, Any] = {}
    algorithm = args.algorithm
    if args.scenario:
        scenario = load_scenario(args.scenario)
        values, algorithm = scenario_values(scenario), algorithm or scenario.algorithm
    values.update(checked_parameters(_parse_params(args.param), "--param "))
    algorithm = algorithm or "gauss-seidel"
    loops = design_loops(values, master_delay=1 if algorithm == "jacobi" else 0,
                         mode=args.mode)
    print("\n".join(table_lines(loops, algorithm)))
    if out is not None:
        try:
            export(loops, out)
        except OSError as error:
            raise CannotWrite(f"cannot write the loop file {out}: {error}") from None
        print(f"loops   {out}")
    return EXIT_OK


def add_run(sub: Any) -> None:
    """The ``run`` command's arguments."""
    run = sub.add_parser("run", help="run a scenario", epilog=EXITS,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("scenario", help="scenario name (see `maglev list`) or .toml path")
    run.add_argument("--param", action="append", default=[], metavar="COMP.NAME=VALUE",
                     help="override a parameter or input start value (repeatable)")
    run.add_argument("--step", type=float, help="communication step, s")
    run.add_argument("--stop", type=float, help="stop time, s")
    run.add_argument("--algorithm", choices=ALGORITHMS)
    run.add_argument("--system", help="system folder, .ssd or .ssp (default: the product's)")
    run.add_argument("--out", help="output folder (default results/SCENARIO)")
    run.add_argument("--output-interval", type=float, metavar="DT",
                     help="record every DT seconds (a multiple of the step), not every step")
    run.add_argument("--format", choices=("csv", "mat"), default="csv",
                     help="the time series as a CSV (FMPy's: a row of names, numbers only) or "
                     "a MATLAB .mat file (one column per variable; full precision, smaller)")
    run.add_argument("--real-time", nargs="?", const=1.0, type=_factor, metavar="FACTOR",
                     help="pace the run to the wall clock at FACTOR x real time (default 1; "
                     "inf: as fast as possible), its lag in the metadata")
    run.add_argument("--no-plot", action="store_true", help="write no PNG")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--input-file", metavar="CSV", help="input signals: a time column and "
                     "inputs as component.variable (FMPy's input CSV)")
    run.add_argument("--parameters", metavar="SSV", help="an SSP parameter set (.ssv); "
                     "--param values win over it")
    for option, what in (("--plot", "plot"), ("--record", "record (the plotted ones too)")):
        run.add_argument(option, action="append", default=[], metavar="VARS",
                         help=f"variables to {what} instead of the scenario's (comma-"
                         f"separated or repeated)")
    run.set_defaults(func=cmd_run)


def add_sweep(sub: Any) -> None:
    """The ``sweep`` command's arguments."""
    sw = sub.add_parser("sweep", help="run a study (many runs over factors) on Dask",
                        epilog=EXITS, formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("study", help="study name (see `maglev list`) or .toml path")
    sw.add_argument("--workers", type=int, help="local worker processes (default: one per "
                    "core)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    sw.add_argument("--serial", action="store_true", help="run in this process, no Dask")
    sw.add_argument("--out", help="output folder (default results/sweeps/STUDY)")
    sw.add_argument("--resume", action="store_true",
                    help="keep the table in --out and run only the runs it lacks")
    sw.add_argument("--keep-series", action="store_true",
                    help="also write each run's time series (series/RUN_ID.csv)")
    sw.add_argument("--system", help="system folder, .ssd or .ssp (default: the scenario's)")
    sw.add_argument("--max-runs", type=int, metavar="N",
                    help="refuse a design of more than N runs before drawing it (default: "
                    "one million)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)


def add_live(sub: Any) -> None:
    """The ``live`` command's arguments."""
    lv = sub.add_parser("live", help="run a scenario paced to the wall clock, watched and "
                        "driven from a browser page", epilog=EXITS,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    lv.add_argument("scenario", nargs="?", default="live",
                    help="scenario name or .toml path (default: live)")
    lv.add_argument("--factor", type=_factor, metavar="F",
                    help="speed, x real time (default 1; inf: as fast as possible)")
    lv.add_argument("--stop-time", type=float, metavar="T", help="stop time, s")
    lv.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (default 127.0.0.1, this machine only)")
    lv.add_argument("--port", type=int, default=0, help="port (default: a free one)")
    lv.add_argument("--no-browser", action="store_true", help="only print the page's URL")
    lv.add_argument("--out", help="output folder (default results/live/SCENARIO); each "
                    "session writes session-N/")
    lv.add_argument("--param", action="append", default=[], metavar="COMP.NAME=VALUE",
                    help="override a parameter or input start value (repeatable)")
    lv.add_argument("--system", help="system folder, .ssd or .ssp (default: the product's)")
    lv.set_defaults(func=cmd_live)


def add_design(sub: Any) -> None:
    """The ``design`` command's arguments."""
    de = sub.add_parser("design", help="loop analysis of the levitation design: per DOF the "
                        "closed-loop poles and the margins the design model predicts",
                        epilog=EXITS, formatter_class=argparse.RawDescriptionHelpFormatter)
    de.add_argument("scenario", nargs="?", help="scenario name or .toml path: its controller "
                    "parameters and its algorithm (default: the controller's defaults)")
    de.add_argument("--param", action="append", default=[], metavar="controller.NAME=VALUE",
                    help="a controller parameter (repeatable; wins over the scenario's)")
    de.add_argument("--algorithm", choices=ALGORITHMS, help="the master (default: the "
                    "scenario's, else gauss-seidel); jacobi adds one sample of delay to the loop")
    de.add_argument("--mode", choices=("gap", "zero_power"), default="gap",
                    help="the levitation mode whose law is analysed (default: gap)")
    de.add_argument("--out", metavar="FILE", help="write the systems, gains and margins to "
                    "FILE.npz (numpy) or FILE.mat (MATLAB)")
    de.set_defaults(func=cmd_design)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="maglev", description="Co-simulation of the maglev "
                                "conveyor vehicle (plant and controller FMUs on an SSP system)",
                                epilog=EXITS, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    add_run(sub)
    info = sub.add_parser("info", help="list the FMUs' parameters, inputs and outputs")
    info.add_argument("component", nargs="?", help="one component (default: all)")
    info.add_argument("filter", nargs="?", default="",
                      help="only names or descriptions containing this (any case)")
    info.add_argument("--system", help="system folder, .ssd or .ssp (default: the product's)")
    info.set_defaults(func=cmd_info)
    sub.add_parser("list", help="list the scenarios").set_defaults(func=cmd_list)
    val = sub.add_parser("validate", help="validate the FMUs and the system file")
    val.add_argument("--system", help="system folder, .ssd or .ssp")
    val.set_defaults(func=cmd_validate)
    plot = sub.add_parser("plot", help="plot a result (.csv, .mat or its .json)")
    plot.add_argument("result")
    plot.add_argument("--variables", nargs="+")
    plot.add_argument("--out", help="PNG path")
    plot.set_defaults(func=cmd_plot)
    report = sub.add_parser("report", help="run the paper's experiments and write a report")
    report.add_argument("--out", default="report")
    report.add_argument("--quiet", action="store_true")
    report.set_defaults(func=cmd_report)
    add_sweep(sub)
    add_live(sub)
    add_margins(sub)
    add_design(sub)
    fmus = sub.add_parser("build-fmus", help="build the FMUs, the system archive (.ssp) and "
                          "the master's compiled step loop for this Python; the FMUs also "
                          "become those of the product's system (`maglev run`'s default)")
    fmus.add_argument("--out", default="fmus", help="output folder (default: fmus)")
    fmus.set_defaults(func=cmd_build_fmus)
    env = sub.add_parser("fmu-env", help="print the environment (export lines) a host "
                         "without Python needs to run the FMUs with this Python")
    env.set_defaults(func=cmd_fmu_env)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="maglev: %(message)s")
    args = parser().parse_args(argv)
    try:
        return _dispatch(args)
    except Interrupted as error:
        print(f"maglev: {error}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("maglev: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader went away (`maglev list | head -1`): no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def _dispatch(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except (UsageError, MissingDependency) as error:  # bad arguments, files, names or
        # values, or a part not installed: one line
        print(f"maglev: error: {cli_wording(str(error))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except CannotWrite as error:  # a full disk: one line saying what was kept
        print(f"maglev: error: {cli_wording(str(error))}", file=sys.stderr)
        return EXIT_CANNOT_WRITE


def entry(argv: Sequence[str] | None = None) -> NoReturn:
    """The `maglev` command: `main`, then exit with its code. A Ctrl-C once `main` has
    returned (while the interpreter shuts down) is ignored: it would end the process by
    SIGINT instead of that code."""
    code = main(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code)


if __name__ == "__main__":
    entry()
