"""The contract between the FMUs' binary (fmus/native) and their Python
side: the binary describes the layout of the memory both share, its constants and the
methods it calls, and an instance whose binary does not fit its Python code is refused
at instantiation, with what differs."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fmus.build_fmu import compile_binary
from tests.fmus.conftest import ROOT, rewritten
from tests.fmus.test_portable import INSTANTIATE

NATIVE = ROOT / "fmus" / "native"


def _sources() -> dict[str, str]:
    """The binary's C files by name."""
    return {file.name: file.read_text() for file in sorted(NATIVE.glob("*.[ch]"))}


def _arguments(format_: str) -> int:
    """The number of arguments a Py_BuildValue format such as "(iddid)" passes."""
    return 0 if format_ == "NULL" else len(format_.strip('"()'))


def test_the_binary_declares_every_method_it_calls_with_its_arguments() -> None:
    source = "\n".join(_sources().values())
    declared = " ".join(re.findall(r'"([^"]*)"',
                                   source.split("#define PYTHON_METHODS")[1].split("\n\n")[0]))
    calls = {(m, _arguments(f)) for m, f in re.findall(
        r'(?:CallMethod\(self->object|CALL\(self), "(\w+)", (NULL|"[^"]*")', source)}
    calls |= {(m, 0) for m in re.findall(r'NO_ARGUMENTS\(\w+, "(\w+)"\)', source)}
    calls |= {(m, 3) for m in re.findall(r'ACCESS\("\w+", "(\w+)"', source)}  # "(KnK)"
    assert len(calls) == 22
    assert {f"{m}/{n}" for m, n in calls} == set(declared.split())


#: a change of the C source, and what the refusal says
MISMATCHES = {
    "a wider field": ("int32_t reserved;", "int64_t reserved;",
                      "Shared.reserved is 16:8 in the binary and 12:4 in the Python code"),
    "a wider count": ("uint32_t n; ", "uint64_t n; ",
                      "SharedTable.n is 0:8 in the binary and 0:4 in the Python code"),
    "another constant": ("#define SERVE_SET 2u", "#define SERVE_SET 4u",
                         "SERVE_SET is 4 in the binary and 2 in the Python code"),
    "a renamed method": ("last_successful_time", "last_good_time",
                         "the binary calls last_good_time, which Instance does not have"),
}


@pytest.mark.slow
@pytest.mark.parametrize("mismatch", MISMATCHES)
def test_a_binary_of_another_layout_is_refused_with_what_differs(
        controller_fmu: Path, mismatch: str, tmp_path: Path) -> None:
    old, new, message = MISMATCHES[mismatch]
    sources = _sources()
    assert any(old in text for text in sources.values())
    changed = tmp_path / "changed"
    changed.mkdir()
    for name, text in sources.items():
        (changed / name).write_text(text.replace(old, new))
    binary = tmp_path / "MaglevController.so"
    compile_binary(binary, changed)

    def change(files: dict[str, bytes]) -> None:
        files["binaries/linux64/MaglevController.so"] = binary.read_bytes()

    refused = rewritten(controller_fmu, tmp_path / "MaglevController.fmu", change)
    done = subprocess.run([sys.executable, "-c", INSTANTIATE, str(refused)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "fmi2Instantiate returned" in done.stdout
    assert ("the FMU's binary and its Python code do not fit together "
            f"({message}): build the FMU again from one checkout") in done.stdout
