"""The house's measurable rules: the room sizes, and that the import contract is configured."""

from __future__ import annotations

from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "revqom_plugin"
ROOMS = ("bitstream", "codec", "fusion", "plots", "formats", "opencood", "deploy", "sim", "experiments")


def python_lines(folder: Path) -> int:
    """Lines of the ``.py`` files under ``folder`` (sub-folders included)."""
    return sum(len(path.read_text(encoding="utf-8").splitlines()) for path in folder.rglob("*.py"))


def test_every_room_exists_and_none_holds_over_35_percent_of_the_code() -> None:
    total = python_lines(PACKAGE)
    sizes = {room: python_lines(PACKAGE / room) for room in ROOMS}
    assert all(sizes.values()), f"empty or missing rooms: {[r for r, n in sizes.items() if not n]}"
    shares = {room: n / total for room, n in sizes.items()}
    assert max(shares.values()) < 0.35, {room: f"{100 * s:.1f} %" for room, s in shares.items()}
    assert sum(sizes.values()) / total > 0.98  # (almost) every line lives in a room


def test_the_import_contract_names_every_room() -> None:
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    named = {part.strip().removeprefix("revqom_plugin.") for layer in layers for part in layer.split("|")}
    assert named == set(ROOMS)
    assert any(c["type"] == "acyclic_siblings" for c in config["contracts"])
