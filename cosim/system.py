"""The system to simulate, read from an SSP 1.0 system structure file with fmpy.ssp.

A system is given as a folder holding `SystemStructure.ssd` (FMU sources relative to
it), as the `.ssd` file itself, or as an `.ssp` archive. fmpy's reader only opens
archives and validates them against the SSP schema, so a folder's `.ssd` is wrapped
into a temporary archive for reading; an archive is extracted for its FMUs.
"""
from __future__ import annotations

import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy.ssp.ssd import read_ssd

from .catalog import did_you_mean
from .errors import UsageError
from .fmu import Component

PRODUCT_SYSTEM = Path(__file__).resolve().parent / "system"


class SystemFileError(UsageError):
    """The system file is missing, malformed, or its connections do not fit the FMUs."""


@dataclass(frozen=True)
class ComponentSpec:
    """A component: instance name, FMU file, parameter values bound in the system file."""

    name: str
    source: Path
    parameters: dict[str, str] = field(default_factory=dict)  # values as written in the file


@dataclass(frozen=True)
class Connection:
    """output start_component.start_variable -> input end_component.end_variable."""

    start_component: str
    start_variable: str
    end_component: str
    end_variable: str

    def __str__(self) -> str:
        return (f"{self.start_component}.{self.start_variable} -> "
                f"{self.end_component}.{self.end_variable}")


@dataclass
class SystemSpec:
    """Components in system-file order (the Gauss-Seidel order) and connections."""

    name: str
    path: Path
    components: list[ComponentSpec]
    connections: list[Connection]
    _scratch: Any = None  # keeps an extracted archive alive

    def component(self, name: str) -> ComponentSpec:
        for c in self.components:
            if c.name == name:
                return c
        names = [c.name for c in self.components]
        raise SystemFileError(f"the system has no component {name!r} (components: "
                              f"{', '.join(names)}){did_you_mean(name, names)}")


def load_system(path: str | Path = PRODUCT_SYSTEM, fmus_needed: bool = True) -> SystemSpec:
    """Read a system folder, `.ssd` file or `.ssp` archive; the product's needs its FMUs
    built unless ``fmus_needed`` is false (its bindings and connections alone)."""
    path = Path(path)
    ssd, root, scratch = _locate(path)
    if not ssd.is_file():
        raise SystemFileError(f"no SystemStructure.ssd at {ssd}")
    description = _read_valid(ssd)
    system = description.system
    components = [_component(ssd, root, element) for element in system.elements]
    connections = []
    for c in system.connections:
        if not c.startElement or not c.endElement:
            raise SystemFileError(f"{ssd}: connection {c.startConnector} -> {c.endConnector} uses a "
                                  f"system connector; only component-to-component connections run")
        connections.append(Connection(c.startElement, c.startConnector, c.endElement,
                                      c.endConnector))
    missing = [c.source.name for c in components if not c.source.is_file()]
    if fmus_needed and missing and path.resolve() == PRODUCT_SYSTEM.resolve():
        raise SystemFileError(f"the product's FMUs are not built here ({', '.join(missing)} "
                              f"missing in {PRODUCT_SYSTEM / 'resources'}): `maglev "
                              f"build-fmus` builds them (`make fmus` in a checkout)")
    spec = SystemSpec(description.name or ssd.stem, path, components, connections, scratch)
    names = [c.name for c in components]
    if len(set(names)) != len(names):
        raise SystemFileError(f"{ssd}: component names are not unique: {names}")
    for connection in connections:
        for end in (connection.start_component, connection.end_component):
            if end not in names:
                raise SystemFileError(f"{ssd}: connection {connection} names an unknown component "
                                      f"{end!r}")
    return spec


def _locate(path: Path) -> tuple[Path, Path, Any]:
    """(the .ssd file, the folder its sources are relative to, the scratch folder an
    archive was unpacked into, kept alive with the system)."""
    if path.is_dir():
        return path / "SystemStructure.ssd", path, None
    if path.suffix == ".ssd":
        return path, path.parent, None
    if path.suffix != ".ssp":
        raise SystemFileError(f"{path} is not a system folder, .ssd or .ssp file")
    if not path.is_file():
        raise SystemFileError(f"no system archive at {path}")
    scratch = tempfile.TemporaryDirectory(prefix="maglev-ssp-")
    try:
        with zipfile.ZipFile(path) as archive:
            archive.extractall(scratch.name)
    except zipfile.BadZipFile as error:
        raise SystemFileError(f"{path} is not an SSP archive ({error})") from None
    return Path(scratch.name) / "SystemStructure.ssd", Path(scratch.name), scratch


def _read_valid(ssd: Path) -> Any:
    """fmpy's reading of the .ssd, validated against the SSP 1.0 schema."""
    with tempfile.TemporaryDirectory() as tmp:
        wrapped = Path(tmp) / "system.ssp"
        with zipfile.ZipFile(wrapped, "w") as archive:
            archive.write(ssd, "SystemStructure.ssd")
        try:
            return read_ssd(str(wrapped), validate=True)
        except Exception as error:  # lxml or schema errors: one line is enough
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise SystemFileError(f"{ssd} is not a valid SSP 1.0 system file: {first}") from None


def _component(ssd: Path, root: Path, element: Any) -> ComponentSpec:
    if element.source is None or not str(element.source).endswith(".fmu"):
        raise SystemFileError(f"{ssd}: component {element.name!r} is not an FMU "
                              f"(source {element.source!r}); only FMU components are supported")
    parameters = {}
    for binding in element.parameterBindings:
        if binding.source:
            raise SystemFileError(f"{ssd}: component {element.name!r} binds parameters from "
                                  f"{binding.source!r}; only inline parameter values are supported")
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                parameters[p.name] = p.value
    return ComponentSpec(element.name, (root / element.source).resolve(), parameters)


def check_connections(system: SystemSpec, components: dict[str, Component]) -> None:
    """Both ends exist, output -> input, same type, same unit; one input, one source."""
    fed: dict[tuple[str, str], Connection] = {}
    for c in system.connections:
        ends = []
        for comp, var in ((c.start_component, c.start_variable), (c.end_component, c.end_variable)):
            variable = components[comp].variables.get(var)
            if variable is None:
                raise SystemFileError(f"connection {c}: {comp} has no variable {var!r}")
            ends.append(variable)
        start, end = ends
        if start.causality != "output" or end.causality != "input":
            raise SystemFileError(f"connection {c}: must go from an output to an input, but "
                               f"{c.start_component}.{c.start_variable} is {start.causality} and "
                               f"{c.end_component}.{c.end_variable} is {end.causality}")
        if start.type != end.type:
            raise SystemFileError(f"connection {c}: types differ ({start.type} -> {end.type})")
        if (start.unit or "") != (end.unit or ""):
            raise SystemFileError(f"connection {c}: units differ ({start.unit!r} -> {end.unit!r})")
        key = (c.end_component, c.end_variable)
        if key in fed:
            raise SystemFileError(f"connections {fed[key]} and {c} both feed the same input")
        fed[key] = c
