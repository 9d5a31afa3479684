"""Build MaglevPlant.fmu and MaglevController.fmu: pythonfmu, our binary, a clean
modelDescription.

    python fmus/build_fmu.py [--out fmus]

Each FMU bundles in resources/ its `src/` package and `maglev_kernels` (the kernel
registry both models share), `maglev_boot.py` (which loads that
code as the FMU's own, apart from whatever the host imported), `maglev_fmi.py` and
`fmu_state.py`, with a requirements.txt of the third-party packages it needs at run
time, and python.txt: the libpython, home and site-packages of the building
interpreter, which the binary uses in a host that has no Python of its own. pythonfmu's builder writes
the modelDescription from the slave class; its binary is replaced by ours,
fmus/native/fmi2_python.c compiled with `cc` (why: fmus/README.md). The build then
writes units (with SI base units) and declared ranges on the variables, output
dependencies (no direct feedthrough: outputs change only in doStep), InitialUnknowns
and a DefaultExperiment, and fails unless fmpy's validate_fmu reports nothing.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

from lxml import etree

ROOT = Path(__file__).resolve().parents[1]
FMUS = ROOT / "fmus"
sys.path[:0] = [str(ROOT / "src"), str(FMUS)]

from pythonfmu.builder import FmuBuilder  # noqa: E402  (before any FMU is loaded)

import controller.interface  # noqa: E402
from cosim.fmu_env import python_txt  # noqa: E402
import plant.interface  # noqa: E402

#: the inputs the outputs depend on at initialization (besides the parameters): the
#: plant's initial state depends on the payload only (commands act from the first step
#: on); the controller's outputs are its first sample of all its inputs
INITIAL_INPUTS = {"plant": ("payload_mass", "payload_x", "payload_y"), "controller": None}

#: the FMUs: script, bundled package, run-time requirements, interface tables
COMPONENTS = {
    "MaglevPlant": ("plant", ["numpy>=1.24,<3", "scipy>=1.10,<2", "numba>=0.60,<0.70"],
                    plant.interface),
    "MaglevController": ("controller", ["numpy>=1.24,<3", "scipy>=1.10,<2", "numba>=0.60,<0.70",
                                        "control>=0.10,<0.11", "threadpoolctl>=3,<4"],
                         controller.interface),
}

#: SI base-unit exponents (kg, m, s, A, rad) of the units the tables use
BASE_UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s^2": {"m": 1, "s": -2},
    "m/s^3": {"m": 1, "s": -3}, "s": {"s": 1},
    "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "kg": {"kg": 1},
    "kg m^2": {"kg": 1, "m": 2}, "A": {"A": 1}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "W": {"kg": 1, "m": 2, "s": -3}, "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2}, "N s/m": {"kg": 1, "s": -1},
    "N m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N m s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "N/A": {"kg": 1, "m": 1, "s": -2, "A": -1},
    "A/V": {"kg": -1, "m": -2, "s": 3, "A": 2}, "ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "1/s": {"s": -1}, "1": {},
}
SCHEMA_ORDER = ["ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions",
                "LogCategories", "DefaultExperiment", "VendorAnnotations", "ModelVariables",
                "ModelStructure"]


def _insert(root: etree._Element, element: etree._Element) -> None:
    """Insert a child where the FMI 2.0 schema wants it."""
    rank = SCHEMA_ORDER.index(element.tag)
    for i, child in enumerate(root):
        if child.tag in SCHEMA_ORDER and SCHEMA_ORDER.index(child.tag) > rank:
            root.insert(i, element)
            return
    root.append(element)


def postprocess(model_description: bytes, table: list, initial_inputs: tuple | None = None
                ) -> bytes:
    """Units, descriptions, ModelStructure and DefaultExperiment for a built FMU;
    ``initial_inputs``: the inputs its outputs depend on at initialization (None: all)."""
    root = etree.fromstring(model_description, etree.XMLParser(remove_blank_text=True))
    by_name = {v.name: v for v in table}
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {sv.get("name"): i for i, sv in enumerate(variables, start=1)}
    used = set()
    for sv in variables:
        v = by_name[sv.get("name")]
        sv.set("description", v.description)
        typed = sv.find(v.type)
        for attribute, bound in (("min", v.minimum), ("max", v.maximum)):
            if bound is not None and v.type in ("Real", "Integer"):
                typed.set(attribute, repr(float(bound)) if v.type == "Real" else str(int(bound)))
        real = sv.find("Real")
        if real is not None:
            unit = v.unit or "1"
            if unit not in BASE_UNITS:
                raise SystemExit(f"{v.name}: unit {unit!r} has no entry in BASE_UNITS")
            real.set("unit", unit)
            used.add(unit)
    units = etree.Element("UnitDefinitions")
    for name in sorted(used):
        unit = etree.SubElement(units, "Unit", name=name)
        if BASE_UNITS[name]:
            etree.SubElement(unit, "BaseUnit", {k: str(e) for k, e in BASE_UNITS[name].items()})
    _insert(root, units)
    _insert(root, etree.Element("DefaultExperiment", startTime="0.0", stopTime="1.0",
                                stepSize="0.001"))
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [sv for sv in variables if sv.get("causality") == "output"]
    listed = etree.SubElement(structure, "Outputs")
    for sv in outputs:  # outputs change only in doStep: no direct feedthrough
        etree.SubElement(listed, "Unknown", index=str(index[sv.get("name")]), dependencies="")
    # InitialUnknowns with their true dependencies: without them every output depends on
    # every input, and the connections form an algebraic loop at initialization
    known = [sv for sv in variables if sv.get("causality") == "parameter"
             or (sv.get("causality") == "input"
                 and (initial_inputs is None or sv.get("name") in initial_inputs))]
    depends = " ".join(str(index[sv.get("name")]) for sv in known)
    initial = etree.SubElement(structure, "InitialUnknowns")
    for sv in outputs:
        etree.SubElement(initial, "Unknown", index=str(index[sv.get("name")]),
                         dependencies=depends)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


NATIVE = FMUS / "native" / "fmi2_python.c"


def compile_binary(target: Path) -> None:
    """Our FMI binary for this platform (linux64), with the system's C compiler."""
    compiler = os.environ.get("CC", "cc")
    command = [compiler, "-shared", "-fPIC", "-O2", "-Wall", "-Wno-format-truncation",
               "-o", str(target), str(NATIVE), "-ldl", "-lpthread"]
    try:
        subprocess.run(command, check=True)
    except (OSError, subprocess.CalledProcessError) as error:
        raise SystemExit(f"compiling {NATIVE.name} failed ({error}); a C compiler (`cc`, or "
                         f"$CC) is needed to build the FMUs") from None


def build(name: str, out_dir: Path) -> Path:
    """Build, post-process and validate one FMU; return its path."""
    from fmpy.validation import validate_fmu

    package, requirements, interface = COMPONENTS[name]
    table = interface.INPUTS + interface.OUTPUTS + interface.parameter_variables()
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp)
        for bundled in (package, "maglev_kernels"):
            shutil.copytree(ROOT / "src" / bundled, stage / bundled,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "README.md"))
        glue = ["maglev_boot.py", "maglev_fmi.py", "fmu_state.py", "native_memory.py",
                f"{package}_native.py"]
        for file in glue:
            shutil.copy(FMUS / file, stage / file)
        (stage / "requirements.txt").write_text("\n".join(requirements) + "\n")
        (stage / "python.txt").write_text(python_txt())
        if package == "controller":  # instances with the default parameters skip the design
            from controller import ControllerParameters, store
            store.write(stage / "designs.json", [ControllerParameters()])
            glue.append("designs.json")
        built = FmuBuilder.build_FMU(
            FMUS / f"{name}.py", dest=stage / "out",
            project_files=[stage / package, stage / "maglev_kernels", *(stage / f for f in glue),
                           stage / "requirements.txt", stage / "python.txt"],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        binary = stage / f"{name}.so"
        compile_binary(binary)
        final = stage / f"{name}.fmu"
        with zipfile.ZipFile(built) as src, zipfile.ZipFile(final, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename.startswith("binaries/"):
                    continue  # pythonfmu's binary: replaced by ours
                data = src.read(info.filename)
                if info.filename == "modelDescription.xml":
                    data = postprocess(data, table, INITIAL_INPUTS[package])
                    guid = etree.fromstring(data).get("guid")
                dst.writestr(info, data)
            dst.write(binary, f"binaries/linux64/{name}.so")
            dst.writestr("resources/guid.txt", guid + "\n")  # checked at instantiation
        problems = validate_fmu(str(final))
        if problems:
            raise SystemExit(f"{name}.fmu does not validate:\n" + "\n".join(problems))
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / f"{name}.fmu"
        shutil.copy(final, target)
    return target


WARM = """
import sys
from cosim.fmu import Component
# no stop time: a long experiment, whose first doStep compiles the kernels and whose
# second is the binary's native step; the second instance initializes with them compiled
for instance in ("warm", "again"):
    c = Component(sys.argv[1], instance)
    c.instantiate(); c.setup(0.0); c.exit_initialization()
    c.do_step(0.0, 1e-3); c.do_step(1e-3, 1e-3)
    c.terminate_and_free()
# then its native step ahead of time, into the build's persistent copy of its code
for key, module in list(sys.modules.items()):
    if key.startswith("_maglev_fmu_") and hasattr(module, "build_native_ahead"):
        try:
            print(f"compiled ahead of time: {module.build_native_ahead()}")
        except Exception as error:  # no C compiler, say: numba's cache serves instead
            print(f"not compiled ahead of time ({type(error).__name__}: {error})")
"""


def warm(fmu: Path) -> float:
    """Instantiate and step ``fmu`` in a fresh process, so that numba compiles its kernels
    into the persistent cache (maglev_boot.py), then compile its native step ahead of
    time there; the seconds it took."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", WARM, str(fmu)], check=True)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=FMUS, help="output folder")
    parser.add_argument("--no-warm", action="store_true",
                        help="do not run the new FMUs once to compile their kernels")
    parser.add_argument("names", nargs="*", default=list(COMPONENTS), help="FMUs to build")
    args = parser.parse_args()
    for name in args.names:
        built = build(name, args.out)
        if args.no_warm:
            print(f"built {built}")
        else:
            print(f"built {built} (two instances, compiling into the cache: "
                  f"{warm(built):.1f} s)")


if __name__ == "__main__":
    main()
