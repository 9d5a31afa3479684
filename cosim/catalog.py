"""Finding names: the variables of a system's FMUs as `maglev info` lists them, read from
the model descriptions alone (no FMU is instantiated), and the nearest known names to an
unknown one for the errors that name it."""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Iterable

from .checks import choices, describe_choices, value_range
from .errors import UsageError

#: causalities a user may set or record, in the order they are listed
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")


class UnknownNameError(UsageError):
    """A component, variable, scenario or study name that does not exist."""


def nearest(name: str, known: Iterable[str], n: int = 3) -> list[str]:
    """The known names closest to ``name``, also comparing what follows "component." on
    either side ("plant.mass" -> "plant.body_mass", "z" -> "plant.z"): the same tail (of
    any component), then tails of the same component that contain it, then difflib's
    closest tails and names."""
    known = list(dict.fromkeys(known))
    component, dot, tail = name.partition(".")
    if not dot:
        component, tail = "", name
    by_tail: dict[str, list[str]] = {}
    for full in known:
        by_tail.setdefault(full.partition(".")[2] if "." in full else full, []).append(full)
    components = {full.partition(".")[0] for full in known if "." in full}
    found = [full for t in by_tail if t.lower() == tail.lower() for full in by_tail[t]]
    tails = [t for t in by_tail if len(tail) >= 3 and tail.lower() in t.lower()]
    tails += difflib.get_close_matches(tail, list(by_tail), n)
    found += [full for t in tails for full in by_tail[t]
              if component not in components or full.partition(".")[0] == component]
    found += difflib.get_close_matches(name, known, n)
    return list(dict.fromkeys(found))[:n]


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """" (did you mean 'plant.body_mass'?)" or "" when nothing is near."""
    close = nearest(name, known)
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


@dataclass(frozen=True)
class Entry:
    """One variable as `maglev info` shows it."""

    name: str  # "component.variable"
    causality: str
    type: str
    unit: str
    range: str
    start: str
    description: str


def entries(component: str, description: Any) -> list[Entry]:
    """The variables of one FMU's model description a user may set or record."""
    rows = []
    for v in description.modelVariables:
        if v.causality not in CAUSALITIES and v.variability != "tunable":
            continue
        named = choices(v)
        if named:
            shown_range = describe_choices(named)
        elif v.type in ("Real", "Integer"):
            low, high = value_range(v)
            shown_range = "" if low is None and high is None else (
                f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]")
        else:
            shown_range = ""
        rows.append(Entry(f"{component}.{v.name}", v.causality, v.type, v.unit or "",
                          shown_range, "" if v.start is None else str(v.start),
                          v.description or ""))
    order = {c: i for i, c in enumerate(CAUSALITIES)}
    return sorted(rows, key=lambda e: order.get(e.causality, len(order)))


def catalog(sources: dict[str, Any], component: str | None = None, text: str = ""
            ) -> list[Entry]:
    """The entries of the components (name -> .fmu path; only ``component`` if given)
    whose name or description contains ``text`` (case-insensitive)."""
    from fmpy import read_model_description

    if component is not None and component not in sources:
        raise UnknownNameError(f"the system has no component {component!r} (components: "
                               f"{', '.join(sources)}){did_you_mean(component, sources)}")
    rows = []
    for name, path in sources.items():
        if component in (None, name):
            try:
                description = read_model_description(str(path), validate=False)
            except Exception as error:  # a missing, unreadable or malformed FMU
                raise UsageError(f"{name}: cannot read the model description of {path} "
                                 f"({error}); `make fmus` builds the product's FMUs") from None
            rows += entries(name, description)
    wanted = text.lower()
    matches = [e for e in rows if wanted in e.name.lower() or wanted in e.description.lower()]
    return sorted(matches, key=lambda e: wanted not in e.name.lower())  # names first


def table(rows: list[Entry]) -> list[str]:
    """The entries as aligned text lines, a header first."""
    head = Entry("name", "causality", "type", "unit", "range", "start", "description")
    cells = [[e.name, e.causality, e.type, e.unit, e.range, e.start, e.description]
             for e in [head, *rows]]
    widths = [max(len(row[i]) for row in cells) for i in range(6)]
    return ["  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[6]
            for row in cells]
