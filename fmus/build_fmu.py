"""Build MaglevPlant.fmu, MaglevController.fmu and the system archive: compiled here,
self-contained, checked where they run, the same bytes in every build.

    maglev build-fmus [--out DIR]             (an installed package)
    python fmus/build_fmu.py [--out DIR]      (a checkout: builds the checkout's code)
    python fmus/build_fmu.py MaglevPlant ...  (only these FMUs)

For each FMU, in a folder laid out as the FMU (`_assemble`):
1. resources/: the model's package, `maglev_kernels` and `maglev_interface` (the kernel
   registry and the interface types both models share), `maglev_boot.py` (which checks
   the files and loads the code as the FMU's own, apart from whatever the host
   imported), the FMI layer (`maglev_fmi.py` and the
   `fmi_*.py` it imports, `fmu_state.py`, `native_memory.py`), the model's native step,
   and `requirements.txt`: the packages a host's Python needs (numba is not one);
2. pythonfmu's builder writes the modelDescription from the slave class; its binary is
   replaced by ours, `native/*.c` (why: fmus/README.md), linked against the
   symbol versions of glibc 2.17;
3. in a process of its own (`COMPILE`), the model's native step is compiled ahead of time
   with numba's pycc into binaries/linux64/ (named by this Python's ABI tag), the
   plant's set-up results of its default parameters are computed into resources/kept/,
   and all Python code is byte-compiled (hash-checked .pyc);
4. resources/manifest.json lists every file with its size and SHA-256; the GUID is
   derived from it and the modelDescription; resources/python.txt (where this Python
   is: a hint for hosts without one) is the one file that depends on the machine;
5. the modelDescription gets units, declared ranges, output dependencies,
   InitialUnknowns and a DefaultExperiment, and the zip fixed time stamps and a fixed
   entry order; the build fails unless fmpy's validate_fmu reports nothing.

With both FMUs, it also writes the system archive (`MaglevConveyor.ssp`: the product's
system file with the two FMUs) and compiles the master's step loop
(`cosim.compiled_steps.build`).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from pathlib import Path

from lxml import etree

FMUS = Path(__file__).resolve().parent
if (FMUS.parent / "src" / "plant").is_dir():  # a checkout: build its own code
    sys.path.insert(0, str(FMUS.parent / "src"))

import controller.interface  # noqa: E402
import maglev_interface  # noqa: E402,F401  (bundled: `_assemble`)
import maglev_kernels  # noqa: E402
import plant.interface  # noqa: E402
from pythonfmu.builder import FmuBuilder  # noqa: E402  (before any FMU is loaded)

#: the inputs the outputs depend on at initialization (besides the parameters): the
#: plant's initial state depends on the payload only (commands act from the first step
#: on); the controller's outputs are its first sample of all its inputs
INITIAL_INPUTS = {"plant": ("payload_mass", "payload_x", "payload_y"), "controller": None}

#: the FMUs: bundled package, what a host's Python needs, interface tables
COMPONENTS = {
    "MaglevPlant": ("plant", ["numpy>=1.24,<3", "scipy>=1.10,<2"], plant.interface),
    "MaglevController": ("controller", ["numpy>=1.24,<3", "scipy>=1.10,<2",
                                        "control>=0.10,<0.11", "threadpoolctl>=3,<4"],
                         controller.interface),
}
GLUE = ["maglev_boot.py", "maglev_fmi.py", "fmi_calls.py", "fmi_shared.py", "fmi_slave.py",
        "fmi_values.py", "fmu_state.py", "native_memory.py"]
PLATFORM = "linux64"
SYSTEM_ARCHIVE = "MaglevConveyor.ssp"
#: the namespace of the GUIDs derived from an FMU's content (uuid5)
GUID_NAMESPACE = uuid.UUID("5a0d1e4c-8f1b-4b8e-9c61-6d61676c6576")
#: the zip entries' time stamp: $SOURCE_DATE_EPOCH where set (reproducible-builds.org),
#: else the earliest a zip can hold
ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: the files of an FMU that are not in its manifest: the modelDescription and guid.txt
#: (which carry the GUID derived from the manifest), the manifest itself, and python.txt
#: (the one file that depends on the machine)
UNLISTED = ("modelDescription.xml", "resources/guid.txt", "resources/manifest.json",
            "resources/python.txt")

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


class BuildError(SystemExit):
    """The FMUs cannot be built here; the message says why and what to do."""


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
                raise BuildError(f"{v.name}: unit {unit!r} has no entry in BASE_UNITS")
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


def compile_binary(target: Path, sources: Path = FMUS / "native") -> None:
    """Our FMI binary for linux64 with the system's C compiler, from copies of the C
    files in ``sources`` beside ``target`` (so that no path of this machine is in it),
    exporting only the fmi2 functions and asking for the symbol versions of glibc 2.17
    (see python_host.c)."""
    compiler = os.environ.get("CC", "cc")
    copies = [Path(shutil.copy(file, target.parent))
              for file in sorted(sources.glob("*.[ch]"))]
    command = [compiler, "-std=gnu11", "-shared", "-fPIC", "-O2", "-Wall",
               "-Wno-format-truncation", "-fvisibility=hidden",
               "-o", target.name, *(copy.name for copy in copies if copy.suffix == ".c"),
               "-Wl,--no-as-needed", "-l:libdl.so.2", "-l:libpthread.so.0"]
    try:
        subprocess.run(command, check=True, cwd=target.parent)
    except (OSError, subprocess.CalledProcessError) as error:
        raise BuildError(f"compiling the FMU binary (fmus/native) failed ({error}); a C "
                         f"compiler (`cc`, or $CC) is needed to build the FMUs") from None
    finally:
        for copy in copies:
            copy.unlink()


#: the build's compiling process (step 3 of the module docstring), in the FMU's folder
#: ``sys.argv[1]``, on its own code: a fresh process with PYTHONHASHSEED fixed, so that
#: every build compiles the same bytes
COMPILE = """
import compileall, py_compile, sys
from pathlib import Path
root = Path(sys.argv[1]); resources = root / "resources"
sys.path.insert(0, str(resources))
slave = __import__((resources / "slavemodule.txt").read_text().strip())
native = __import__(sys.argv[2])
print(f"compiled ahead of time: {native.build_native_ahead(root).relative_to(root)}")
if hasattr(slave, "keep_set_up_results"):
    print(f"kept set-up results: {slave.keep_set_up_results()}")
compileall.compile_dir(resources, ddir="resources", quiet=2,
                       invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
"""


def reproducible_environment() -> dict[str, str]:
    """The environment of a compiling process: the same bytes in every build on one
    machine (a fixed string hash seed; numba reads and writes no cache). BLAS keeps the
    threads it would have in a host: the plant's set-up results depend on them in the
    last bits, and those a host computes itself (other parameters) are so the same."""
    env = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def _compile(root: Path, package: str) -> None:
    """Step 3 of the module docstring, in the FMU's folder ``root``."""
    try:
        subprocess.run([sys.executable, "-c", COMPILE, str(root), f"{package}_native"],
                       check=True, env=reproducible_environment())
    except subprocess.CalledProcessError as error:
        raise BuildError(f"compiling the native step of {package} failed ({error}): numba's "
                         f"pycc needs numba, setuptools (Python 3.12 on) and a C "
                         f"compiler") from None


def _assemble(name: str, tree: Path) -> None:
    """Steps 1 to 3 of the module docstring: the FMU's files in ``tree``."""
    package, requirements, interface = COMPONENTS[name]
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp)
        for bundled in (package, "maglev_kernels", "maglev_interface"):
            source = Path(sys.modules[bundled].__file__).parent  # type: ignore[arg-type]
            shutil.copytree(source, stage / bundled,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "README.md"))
        glue = [*GLUE, f"{package}_native.py"]
        for file in glue:
            shutil.copy(FMUS / file, stage / file)
        (stage / "requirements.txt").write_text("\n".join(requirements) + "\n")
        if package == "controller":  # instances with the default parameters skip the design
            from controller import ControllerParameters, store
            store.write(stage / "designs.json", [ControllerParameters()])
            glue.append("designs.json")
        built = FmuBuilder.build_FMU(
            FMUS / f"{name}.py", dest=stage / "out",
            project_files=[stage / package, stage / "maglev_kernels", stage / "maglev_interface",
                           *(stage / f for f in glue),
                           stage / "requirements.txt"],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        with zipfile.ZipFile(built) as archive:
            archive.extractall(tree)
    shutil.rmtree(tree / "binaries")  # pythonfmu's binary: replaced by ours
    binaries = tree / "binaries" / PLATFORM
    binaries.mkdir(parents=True)
    compile_binary(binaries / f"{name}.so")
    table = interface.INPUTS + interface.OUTPUTS + interface.parameter_variables()
    description = tree / "modelDescription.xml"
    description.write_bytes(postprocess(description.read_bytes(), table, INITIAL_INPUTS[package]))
    _compile(tree, package)


def _files(tree: Path) -> list[str]:
    """The files under ``tree``, as zip entry names, in a fixed order."""
    return sorted(p.relative_to(tree).as_posix() for p in tree.rglob("*") if p.is_file())


def _seal(tree: Path) -> str:
    """Step 4 of the module docstring: manifest, GUID and python.txt in ``tree``; the
    GUID."""
    listed = {name: maglev_kernels.ahead.digest((tree / name).read_bytes())
              for name in _files(tree) if name not in UNLISTED}
    manifest = json.dumps({"format": "maglev-fmu-manifest/1", "files": listed}, indent=1,
                          sort_keys=True).encode()
    (tree / "resources" / "manifest.json").write_bytes(manifest)
    description = tree / "modelDescription.xml"
    root = etree.fromstring(description.read_bytes())
    root.set("guid", "")
    if "SOURCE_DATE_EPOCH" in os.environ:
        stamp = time.gmtime(int(os.environ["SOURCE_DATE_EPOCH"]))
        root.set("generationDateAndTime", time.strftime("%Y-%m-%dT%H:%M:%SZ", stamp))
    else:  # optional in FMI 2.0, and a build's time would make every build differ
        root.attrib.pop("generationDateAndTime", None)
    unsealed = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    guid = "{%s}" % uuid.uuid5(GUID_NAMESPACE, hashlib.sha256(manifest + unsealed).hexdigest())
    root.set("guid", guid)
    description.write_bytes(etree.tostring(root, xml_declaration=True, encoding="UTF-8",
                                           pretty_print=True))
    (tree / "resources" / "guid.txt").write_text(guid + "\n")  # checked at instantiation
    from cosim.fmu_env import python_txt
    (tree / "resources" / "python.txt").write_text(python_txt())
    return guid


def zip_reproducibly(entries: dict[str, bytes], target: Path) -> None:
    """``entries`` (name: bytes) as a zip at ``target``: names in order, a fixed time
    stamp, modes 0755 for shared libraries and 0644 for the rest; written beside it and
    renamed, so that a reader never sees half an archive."""
    stamp = ZIP_TIME
    if "SOURCE_DATE_EPOCH" in os.environ:
        stamp = max(ZIP_TIME, time.gmtime(int(os.environ["SOURCE_DATE_EPOCH"]))[:6])
    partial = target.with_name(f".{target.name}.partial")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=stamp)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # Unix: the modes below count
            info.external_attr = (0o100755 if name.endswith(".so") else 0o100644) << 16
            archive.writestr(info, entries[name])
    os.replace(partial, target)


def build(name: str, out_dir: Path) -> Path:
    """Build, seal and validate one FMU into ``out_dir``; return its path."""
    from fmpy.validation import validate_fmu

    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / name
        _assemble(name, tree)
        _seal(tree)
        built = Path(tmp) / f"{name}.fmu"
        zip_reproducibly({n: (tree / n).read_bytes() for n in _files(tree)}, built)
        problems = validate_fmu(str(built))
        if problems:
            raise BuildError(f"{name}.fmu does not validate:\n" + "\n".join(problems))
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / f"{name}.fmu"
        shutil.copy(built, target.with_name(f".{target.name}.partial"))
        os.replace(target.with_name(f".{target.name}.partial"), target)
    return target


def system_archive(fmus: list[Path], out_dir: Path) -> Path:
    """The product's system file with ``fmus`` under resources/, as an .ssp archive."""
    import cosim.system
    ssd = Path(cosim.system.PRODUCT_SYSTEM) / "SystemStructure.ssd"
    entries = {"SystemStructure.ssd": ssd.read_bytes(),
               **{f"resources/{fmu.name}": fmu.read_bytes() for fmu in fmus}}
    target = out_dir / SYSTEM_ARCHIVE
    zip_reproducibly(entries, target)
    return target


def product_system(fmus: list[Path]) -> str:
    """Copy ``fmus`` into the product's system folder (what `maglev run` runs by default:
    an unpacked SSP with the FMUs under resources/); what was done."""
    import cosim.system
    folder = Path(cosim.system.PRODUCT_SYSTEM) / "resources"
    try:
        folder.mkdir(exist_ok=True)
        for fmu in fmus:
            if fmu.resolve() != (folder / fmu.name).resolve():
                shutil.copy(fmu, folder / fmu.name)
    except OSError as error:
        return (f"the product's system folder cannot take the FMUs ({error}): run them with "
                f"`maglev run SCENARIO --system {fmus[0].parent / SYSTEM_ARCHIVE}`")
    return f"copied the FMUs into {folder} (`maglev run`'s default system)"


def step_loop() -> str:
    """Compile the master's step loop (`cosim.compiled_steps.build`) in a compiling
    process; what it says."""
    done = subprocess.run([sys.executable, "-c", "from cosim.compiled_steps import build; "
                           "print(build())"], env=reproducible_environment(),
                          capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        return f"the master's step loop is not compiled ({last}): runs use its Python loop"
    return f"compiled the master's step loop: {done.stdout.strip()}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="maglev build-fmus",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("fmus"),
                        help="output folder (default: fmus)")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"only these FMUs ({', '.join(COMPONENTS)}; default: both, the "
                             f"system archive and the master's step loop)")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(COMPONENTS))
    if unknown:
        parser.error(f"no FMU named {', '.join(unknown)} (there are {', '.join(COMPONENTS)})")
    started = time.perf_counter()
    built = []
    for name in args.names or list(COMPONENTS):
        built.append(build(name, args.out))
        print(f"built {built[-1]} ({time.perf_counter() - started:.0f} s)", flush=True)
    if not args.names:
        print(f"built {system_archive(built, args.out)}")
        print(product_system(built))
        print(step_loop())


if __name__ == "__main__":
    main()
