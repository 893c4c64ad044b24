"""The wheel carries what the console scripts need, and works outside the checkout."""

from __future__ import annotations

import email
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                            "-w", str(out), "-q"], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    wheels = list(out.glob("revqom_plugin-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _names(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as archive:
        return set(archive.namelist())


def test_wheel_holds_every_module_hypes_file_and_the_license(wheel: Path) -> None:
    names = _names(wheel)
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "revqom_plugin").rglob("*.py")}
    assert modules <= names, sorted(modules - names)
    hypes = {f"revqom_plugin/hypes_yaml/{p.relative_to(ROOT / 'hypes_yaml').as_posix()}"
             for p in (ROOT / "hypes_yaml").rglob("*.yaml")}
    assert hypes and hypes <= names, sorted(hypes - names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not any(n.startswith(("tests/", "tools/", "docs/")) for n in names)


def test_wheel_metadata_scripts_and_extras(wheel: Path) -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    with zipfile.ZipFile(wheel) as archive:
        info = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
        metadata = email.message_from_bytes(archive.read(info))
        entry_points = archive.read(info.replace("METADATA", "entry_points.txt")).decode()
    for script, target in project["scripts"].items():
        assert f"{script} = {target}" in entry_points
    assert set(metadata.get_all("Provides-Extra")) == {"sim", "opencoodx", "dev"}
    requirements = metadata.get_all("Requires-Dist")
    assert any(r.startswith("open3d") and 'extra == "sim"' in r for r in requirements)
    assert not any(r.startswith("spconv") for r in requirements), "no extra may force the CPU spconv wheel"
    assert metadata["License-Expression"] == "MIT"


def test_installed_wheel_finds_its_hypes_from_another_folder(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(wheel),
                              "-q"], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import revqom_plugin, revqom_plugin.shipped_hypes as s; "
            "print(revqom_plugin.__file__); print(s.shipped_hypes_file('synthetic/point_pillar_cobevt.yaml'))")
    run = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(target)})
    assert run.returncode == 0, run.stderr[-3000:]
    package_file, hypes_file = run.stdout.split()
    assert Path(package_file).is_relative_to(target), package_file  # the wheel's copy, not the checkout
    assert Path(hypes_file).read_text() == (ROOT / "hypes_yaml/synthetic/point_pillar_cobevt.yaml").read_text()
