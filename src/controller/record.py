"""The controller's state as one record: the controller and its two parts (levitation,
propulsion) keep everything a sample changes as fields of one structured array
(`controller.STATE_DTYPE`), which the Python sample and the FMU's compiled step both run
on and the FMU state is made of."""
from __future__ import annotations

from typing import Any

import numpy as np


class RecordField:
    """An attribute of a `RecordPart` that is a field of its ``record``, keyed by the
    part's `RecordPart.PREFIX` and ``name`` (default: the attribute's name). A scalar reads
    as a NumPy scalar, an array as a view into the record; setting either copies into it.
    """

    def __init__(self, dtype: Any, shape: tuple[int, ...] = (), name: str = "") -> None:
        self.dtype, self.shape, self.name, self.key = dtype, shape, name, name

    def __set_name__(self, owner: type, attribute: str) -> None:
        self.key = getattr(owner, "PREFIX", "") + (self.name or attribute)

    def __get__(self, part: Any, owner: type | None = None) -> Any:
        if part is None:
            return self
        value = part.record[self.key]
        return value if self.shape else value[()]

    def __set__(self, part: Any, value: Any) -> None:
        part.record[self.key] = value


class RecordPart:
    """A part of the controller whose state is its `RecordField` attributes."""

    PREFIX = ""
    record: np.ndarray

    @classmethod
    def record_fields(cls) -> list[tuple[str, Any, tuple[int, ...]]]:
        """The fields of this part in the record: key, dtype, shape."""
        return [(f.key, f.dtype, f.shape) for f in vars(cls).values()
                if isinstance(f, RecordField)]

    def use_record(self, record: np.ndarray | None) -> None:
        """Keep the state in ``record`` (a 0-d structured array with this part's fields),
        or, given None, in a record of this part alone."""
        self.record = (record if record is not None
                       else np.zeros((), np.dtype(self.record_fields())))

    def clear(self) -> None:
        """Set this part's fields to zero."""
        for key, _, _ in self.record_fields():
            self.record[key] = 0
