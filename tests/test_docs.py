"""The READMEs' generated blocks are current (`make docs`), and the block editing works."""
from __future__ import annotations

import pytest

from cosim import docs


@pytest.mark.parametrize("relative, name", [(path, name) for path, names in docs.GENERATED.items()
                                            for name in names if name not in docs.SLOW])
def test_generated_block_is_current(relative: str, name: str) -> None:
    text = (docs.ROOT / relative).read_text()
    assert docs.block(text, name, relative) == docs.RENDER[name]().strip("\n"), (
        f"{relative}: block {name} is not current; run `make docs`")


def test_a_block_is_replaced_between_its_markers_only() -> None:
    text = (f"intro\n{docs.begin_marker('x')}\nold\nlines\n{docs.end_marker('x')}\nrest\n")
    new = docs.with_block(text, "x", "new")
    assert new == f"intro\n{docs.begin_marker('x')}\n\nnew\n\n{docs.end_marker('x')}\nrest\n"
    assert docs.block(new, "x") == "new"
    assert docs.with_block(new, "x", "new") == new  # idempotent


@pytest.mark.parametrize("text, message", [
    ("no markers", "needs exactly one"),
    (f"{docs.begin_marker('x')}\n{docs.begin_marker('x')}\n{docs.end_marker('x')}", "exactly one"),
    (f"{docs.end_marker('x')}\n{docs.begin_marker('x')}", "comes before"),
])
def test_missing_or_misplaced_markers_are_named(text: str, message: str) -> None:
    with pytest.raises(docs.DocsError, match=message):
        docs.with_block(text, "x", "new", "README.md")


def test_update_rewrites_a_stale_block_and_leaves_current_ones(tmp_path, monkeypatch) -> None:
    (tmp_path / "A.md").write_text(f"{docs.begin_marker('a')}\nstale\n{docs.end_marker('a')}\n")
    current = docs.with_block(f"{docs.begin_marker('b')}\n{docs.end_marker('b')}\n", "b", "B")
    (tmp_path / "B.md").write_text(current)
    monkeypatch.setattr(docs, "GENERATED", {"A.md": ("a",), "B.md": ("b",)})
    monkeypatch.setattr(docs, "RENDER", {"a": lambda: "A", "b": lambda: "B"})
    assert docs.update(tmp_path) == [tmp_path / "A.md"]
    assert docs.block((tmp_path / "A.md").read_text(), "a") == "A"
    assert docs.update(tmp_path) == []
    assert (tmp_path / "B.md").read_text() == current
