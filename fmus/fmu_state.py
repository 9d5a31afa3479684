"""The serialized FMU state: a versioned blob of plain numbers that cannot run code.

Layout (little-endian)::

    magic    8 bytes  b"MGLVSTAT"
    version  u16      FORMAT_VERSION
    reserved u16      0
    layout   u32      length of the layout text
    payload  u64      length of the payload
    guid     36 bytes the FMU's GUID (ASCII)
    digest   32 bytes SHA-256 of everything after this field
    layout   JSON list of [name, kind, shape]: kind "f" float64, "i" int64, "b" bool
             (one byte, 0 or 1), "s" UTF-8 text (shape = [byte length])
    payload  the values in layout order

`decode` checks length, digest, magic, version and GUID, parses the layout as JSON
(data only), requires it to equal the layout the instance itself would write, then
reads the numbers (finite floats, 0/1 booleans, valid UTF-8). Nothing in a blob is
imported, called or looked up by name: the names only have to match the instance's
own list. Round trips are bitwise (raw float64).
"""
from __future__ import annotations

import hashlib
import json
import math
import struct
from typing import Any

import numpy as np

MAGIC = b"MGLVSTAT"
FORMAT_VERSION = 1
HEADER = struct.Struct("<8sHHIQ36s32s")
KINDS: dict[str, np.dtype] = {"f": np.dtype("<f8"), "i": np.dtype("<i8"), "b": np.dtype("u1")}


class FmiLayerError(Exception):
    """Base of the errors the FMUs' FMI layer (maglev_fmi, fmu_state) raises; it never lets
    one out to the host: each becomes the fmi2Status of the call it happened in."""


class StateError(FmiLayerError, ValueError):
    """A serialized FMU state is corrupt, truncated, foreign or of another version."""


def _entry(name: str, value: Any) -> tuple[list, bytes]:
    if isinstance(value, str):
        data = value.encode("utf-8")
        return [name, "s", [len(data)]], data
    array = np.asarray(value)
    kind = {"f": "f", "i": "i", "u": "i", "b": "b"}.get(array.dtype.kind)
    if kind is None:
        raise TypeError(f"state item {name!r} has no plain-number type ({array.dtype})")
    return [name, kind, list(array.shape)], np.ascontiguousarray(array, KINDS[kind]).tobytes()


def items_of(record: np.ndarray) -> dict[str, Any]:
    """The fields of a structured ``record`` (a model's state record) as state items."""
    return {name: record[name] for name in record.dtype.names or ()}


def layout_of(items: dict[str, Any]) -> list[list]:
    """The layout `encode` writes for these items."""
    return [_entry(name, value)[0] for name, value in items.items()]


def encode(guid: str, items: dict[str, Any]) -> bytes:
    """The blob of ``items`` (name -> float, int, bool, str or numeric array)."""
    entries = [_entry(name, value) for name, value in items.items()]
    layout = json.dumps([e[0] for e in entries], separators=(",", ":")).encode()
    payload = b"".join(e[1] for e in entries)
    body = layout + payload
    fields = struct.pack("<8sHHIQ36s", MAGIC, FORMAT_VERSION, 0, len(layout), len(payload),
                         guid.encode("ascii")[:36].ljust(36, b"\0"))
    digest = hashlib.sha256(fields + body).digest()
    return fields + digest + body


def _same_layout(found: Any, expected: list[list]) -> bool:
    if not isinstance(found, list) or len(found) != len(expected):
        return False
    for entry, want in zip(found, expected):
        if not (isinstance(entry, list) and len(entry) == 3 and entry[:2] == want[:2]
                and isinstance(entry[2], list)
                and all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n < 2 ** 31
                        for n in entry[2])):
            return False
        if entry[1] != "s" and entry[2] != want[2]:
            return False
    return True


def decode(blob: bytes, guid: str, expected: list[list]) -> dict[str, Any]:
    """Validate a blob completely and return its items; raise `StateError` naming why."""
    if len(blob) < HEADER.size:
        raise StateError(f"FMU state of {len(blob)} bytes is truncated (header is "
                         f"{HEADER.size} bytes)")
    magic, version, _, layout_len, payload_len, found_guid, digest = HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise StateError("not an FMU state of this project (wrong magic bytes)")
    if HEADER.size + layout_len + payload_len != len(blob):
        raise StateError(f"FMU state length {len(blob)} does not match its header "
                         f"({HEADER.size} + {layout_len} + {payload_len}): truncated or padded")
    if hashlib.sha256(blob[:HEADER.size - 32] + blob[HEADER.size:]).digest() != digest:
        raise StateError("FMU state checksum mismatch: the bytes were changed")
    if version != FORMAT_VERSION:
        raise StateError(f"FMU state format version {version}; this FMU reads version "
                         f"{FORMAT_VERSION}")
    found_guid = found_guid.rstrip(b"\0")
    if found_guid != guid.encode("ascii")[:36]:
        raise StateError(f"FMU state belongs to another FMU (GUID "
                         f"{found_guid.decode('ascii', 'replace')}, this is {guid})")
    try:
        layout = json.loads(blob[HEADER.size:HEADER.size + layout_len].decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise StateError("FMU state layout is not readable") from None
    if not _same_layout(layout, expected):
        raise StateError("FMU state layout differs from this FMU's (another build or version)")
    return _read_payload(blob[HEADER.size + layout_len:], layout)


def _read_payload(payload: bytes, layout: list[list]) -> dict[str, Any]:
    items: dict[str, Any] = {}
    offset = 0
    for name, kind, shape in layout:
        if kind == "s":
            size = shape[0]
        else:
            size = KINDS[kind].itemsize * math.prod(shape)
        chunk = payload[offset:offset + size]
        if len(chunk) != size:
            raise StateError("FMU state payload is shorter than its layout")
        offset += size
        if kind == "s":
            try:
                items[name] = chunk.decode("utf-8")
            except UnicodeDecodeError:
                raise StateError(f"FMU state item {name} is not valid text") from None
            continue
        array = np.frombuffer(chunk, KINDS[kind]).reshape(shape)
        if kind == "f" and not np.isfinite(array).all():
            raise StateError(f"FMU state item {name} is not finite")
        if kind == "b":
            if (array > 1).any():
                raise StateError(f"FMU state item {name} is not a boolean")
            array = array.astype(bool)
        items[name] = array.copy() if shape else array[()].item()
    if offset != len(payload):
        raise StateError("FMU state payload is longer than its layout")
    return items
