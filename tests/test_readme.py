"""The README's Layout names every module of the tree, and its Architecture names functions that
exist: the documentation of the structure cannot drift from the structure."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()
PACKAGES = ("protocol", "daemon", "sim_server", "dashboards", "experiments")


def _section(title: str) -> str:
    start = README.index(f"## {title}")
    return README[start:README.index("\n## ", start + 3)]


def _layout_blocks() -> dict[str, str]:
    """Package -> its text in the Layout block (up to the next package's line)."""
    block = _section("Layout").split("```")[1]
    out: dict[str, str] = {}
    current = None
    for line in block.splitlines():
        head = line.split("/", 1)[0].strip() if not line.startswith(" ") else None
        if head in PACKAGES + ("tests",):
            current = head
            out[current] = ""
        if current is not None:
            out[current] += line + "\n"
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_layout_names_every_module_of_the_package(package: str) -> None:
    text = _layout_blocks()[package]
    words = set(re.findall(r"[a-z_]+", text))
    for path in sorted((REPO / package).rglob("*.py")):
        if path.stem == "__init__":
            continue
        assert path.stem in words, f"README Layout does not name {path.relative_to(REPO)}"


def test_architecture_names_functions_that_exist() -> None:
    text = _section("Architecture: one tick, wire to wire")
    for dotted in sorted(set(re.findall(r"`((?:protocol|daemon|sim_server)\.[\w.]+)", text))):
        parts = dotted.split(".")
        for cut in range(len(parts), 0, -1):  # the longest importable module prefix
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            for attr in parts[cut:]:
                assert hasattr(obj, attr), f"README Architecture: {dotted} does not exist"
                obj = getattr(obj, attr)
            break
        else:
            raise AssertionError(f"README Architecture: no module in {dotted}")
