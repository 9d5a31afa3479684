"""Inputs and parameter sets in the standard files other tools read and write.

- An input file is a CSV as FMPy and fmusim take one: a header row of names, ``time``
  first, then FMU inputs as "component.variable" (quoted or not), then one row of numbers
  per time (``true``/``false`` also for Booleans). Times do not decrease; a time given
  twice is a step (the second row holds from that time on). Each column becomes an
  `InputTable` resolved as FMPy does: a continuous Real input is interpolated linearly,
  any other input is held.
- A parameter file is an SSP 1.0 ParameterValues file (``.ssv``): an ``ssv:ParameterSet``
  whose ``ssv:Parameters`` hold ``ssv:Parameter name="component.variable"`` elements with
  one ``ssv:Real``, ``ssv:Integer``, ``ssv:Boolean``, ``ssv:String`` or
  ``ssv:Enumeration`` child carrying ``value``.

Neither file is trusted: a size limit, no entities, no DTD, no network; every error names
the file, the line and the variable.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .errors import UsageError
from .scenario import InputTable

SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSV_TYPES = {"Real": ("Real",), "Integer": ("Integer", "Enumeration"),
             "Boolean": ("Boolean",), "String": ("String",),
             "Enumeration": ("Enumeration", "Integer")}
MAX_BYTES = 64 * 2**20  # a larger file is refused before it is read


class InputFileError(UsageError):
    """An input or parameter file is missing, too large or malformed."""


@dataclass(frozen=True)
class FileParameter:
    """One value of a parameter file: "component.variable", the ssv type, the value as
    written, where ("set.ssv line 7") and the unit an ssv:Real names."""

    name: str
    type: str
    value: str
    where: str
    unit: str | None = None  # of an ssv:Real, if it names one


def _text(path: Path, kind: str) -> str:
    if not path.is_file():
        raise InputFileError(f"no {kind} at {path}")
    if path.stat().st_size > MAX_BYTES:
        raise InputFileError(f"{path}: larger than {MAX_BYTES // 2**20} MB; refused")
    try:
        return path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise InputFileError(f"{path}: cannot be read as UTF-8 text ({error})") from None


def read_input_file(path: str | Path) -> tuple[InputTable, ...]:
    """The input tables of a CSV input file (interpolation "auto": see the module)."""
    path = Path(path)
    rows = csv.reader(io.StringIO(_text(path, "input file")))
    header = [name.strip() for name in next(rows, [])]
    if not header or header[0].lower() != "time":
        raise InputFileError(f"{path} line 1: the first column must be 'time', got "
                             f"{header[0] if header else 'an empty file'!r}")
    for name in header[1:]:
        if "." not in name or header.count(name) > 1:
            raise InputFileError(f"{path} line 1: column {name!r} must be a unique "
                                 f"'component.variable'")
    times: list[float] = []
    lines: list[int] = []
    columns: list[list[Any]] = [[] for _ in header[1:]]
    for row in rows:
        where = f"{path} line {rows.line_num}"
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise InputFileError(f"{where}: {len(row)} values for {len(header)} columns")
        time = _cell(row[0], where, "time")
        if times and time < times[-1]:
            raise InputFileError(f"{where}: time {time!r} lies before {times[-1]!r}")
        times.append(time)
        lines.append(rows.line_num)
        for column, name, cell in zip(columns, header[1:], row[1:]):
            column.append(_cell(cell, where, name))
    if not times:
        raise InputFileError(f"{path}: no rows after the header")
    return tuple(InputTable(name, tuple(times), tuple(values), "auto", tuple(lines))
                 for name, values in zip(header[1:], columns))


def _cell(text: str, where: str, name: str) -> Any:
    lowered = text.strip().lower()
    if lowered in ("true", "false") and name != "time":
        return lowered == "true"
    try:
        value = float(lowered)
    except ValueError:
        value = float("nan")
    if value != value or value in (float("inf"), float("-inf")):
        raise InputFileError(f"{where}, {name}: {text.strip()!r} is not a finite number")
    return value


def resolved(table: InputTable, variable: Any) -> InputTable:
    """A table of an input file ("auto") with the interpolation FMPy gives the variable."""
    if table.interpolation != "auto":
        return table
    linear = variable.type == "Real" and variable.variability == "continuous"
    return replace(table, interpolation="linear" if linear else "hold")


def read_parameter_file(path: str | Path) -> tuple[FileParameter, ...]:
    """The parameters of an SSP 1.0 ParameterValues file, in file order."""
    from lxml import etree

    path = Path(path)
    text = _text(path, "parameter file")
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             huge_tree=False, remove_comments=True)
    try:
        root = etree.fromstring(text.encode(), parser)
    except etree.XMLSyntaxError as error:
        raise InputFileError(f"{path} line {error.lineno}: not well-formed XML "
                             f"({error.msg})") from None
    if root.tag != f"{{{SSV}}}ParameterSet":
        raise InputFileError(f"{path} line {root.sourceline}: the root must be "
                             f"ssv:ParameterSet of {SSV}, got {root.tag}")
    schema = _schema()
    if not schema.validate(root):
        entry = schema.error_log[0]
        raise InputFileError(f"{path} line {entry.line}: not a valid SSP 1.0 parameter set "
                             f"({entry.message})")
    found = []
    for element in root.iter(f"{{{SSV}}}Parameter"):
        found.append(_parameter(element, f"{path} line {element.sourceline}"))
    names = [p.name for p in found]
    for p in found:
        if names.count(p.name) > 1:
            raise InputFileError(f"{p.where}: {p.name} is given more than once")
    return tuple(found)


def _schema() -> Any:
    """The SSP 1.0 ParameterValues schema fmpy ships (its SSP reader validates with it)."""
    import fmpy.ssp
    from lxml import etree

    folder = Path(fmpy.ssp.__file__).parent / "schema"
    return etree.XMLSchema(file=str(folder / "SystemStructureParameterValues.xsd"))


def _parameter(element: Any, where: str) -> FileParameter:
    name = (element.get("name") or "").strip()
    if "." not in name:
        raise InputFileError(f"{where}: parameter name {name!r} must be 'component.variable'")
    values = [child for child in element if isinstance(child.tag, str)
              and child.tag.startswith(f"{{{SSV}}}")
              and child.tag.partition("}")[2] in SSV_TYPES]
    if len(values) != 1 or values[0].get("value") is None:
        raise InputFileError(f"{where}, {name}: needs exactly one of "
                             f"{', '.join('ssv:' + t for t in SSV_TYPES)} with a value")
    return FileParameter(name, values[0].tag.partition("}")[2], values[0].get("value"),
                         where, values[0].get("unit"))
