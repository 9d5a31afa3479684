"""Habits the linters do not check: no function in src/, cosim/ or fmus/ longer than 60
lines (ruff checks complexity <= 12, mypy that every function is typed: `make lint`)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LONGEST = 60  # lines, decorators and docstring included


def long_functions(files: list[Path], root: Path = ROOT) -> list[str]:
    """'path:line name (n lines)' (path below ``root``) of every function longer than
    `LONGEST` lines."""
    found = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                start = min([node.lineno] + [d.lineno for d in node.decorator_list])
                lines = node.end_lineno - start + 1
                if lines > LONGEST:
                    found.append(f"{path.relative_to(root)}:{start} {node.name} ({lines} lines)")
    return found


def test_no_function_in_src_cosim_or_fmus_is_longer_than_60_lines() -> None:
    files = sorted(ROOT.glob("src/*/*.py")) + sorted(ROOT.glob("cosim/*.py")) + sorted(
        ROOT.glob("fmus/*.py"))
    assert len(files) > 30
    assert long_functions(files) == []


def test_the_length_check_finds_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(LONGEST))
    source = tmp_path / "long.py"
    source.write_text(f"def short():\n    pass\n\n\n@decorated\ndef long():\n{body}\n")
    assert long_functions([source], tmp_path) == [f"long.py:5 long ({LONGEST + 2} lines)"]
