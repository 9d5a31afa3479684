"""The product system with built FMUs, and modified copies of it for error cases."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

import pytest

ROOT = Path(__file__).resolve().parents[2]
SYSTEM = ROOT / "cosim" / "system"


def ideal_drive_copper(p, thrust: float) -> float:
    """Copper loss (W) of ideal six-step at a net thrust (N): equal currents in the four
    drives, I = F / (3/pi k_peak N (2 + 2 s)) with s the rear drives' ratio, two phases
    conducting, 4 x 2 R I^2."""
    import math

    current = thrust / (3.0 / math.pi * p.thrust_constant * p.drive_turns
                        * (2.0 + 2.0 * p.rear_drive_ratio))
    return 4 * 2 * p.drive_phase_resistance * current ** 2


def interface_links() -> set[str]:
    """The product system's connections as the interface tables imply them: every
    controller input the plant outputs, every plant input the controller outputs."""
    from controller import interface as controller_side
    from plant import interface as plant_side

    def links(start: str, outputs: list, end: str, inputs: list) -> set[str]:
        names = {v.name for v in outputs}
        return {f"{start}.{v.name} -> {end}.{v.name}" for v in inputs if v.name in names}

    return (links("plant", plant_side.OUTPUTS, "controller", controller_side.INPUTS)
            | links("controller", controller_side.OUTPUTS, "plant", plant_side.INPUTS))


@pytest.fixture(scope="session")
def product_system() -> Path:
    """cosim/system with its FMUs in resources/ (`make test` puts them there)."""
    for name in ("MaglevPlant", "MaglevController"):
        target = SYSTEM / "resources" / f"{name}.fmu"
        built = ROOT / "fmus" / f"{name}.fmu"
        if not built.exists():
            subprocess.run([sys.executable, str(ROOT / "fmus" / "build_fmu.py"), name], check=True)
        if not target.exists() or target.stat().st_mtime < built.stat().st_mtime:
            target.parent.mkdir(exist_ok=True)
            shutil.copy(built, target)
    return SYSTEM


@pytest.fixture
def system_copy(product_system: Path, tmp_path: Path) -> Callable[..., Path]:
    """A copy of the system folder with text replacements in its .ssd."""
    def make(*replacements: tuple[str, str], fmus: dict[str, Path] | None = None) -> Path:
        folder = tmp_path / "system"
        (folder / "resources").mkdir(parents=True)
        text = (product_system / "SystemStructure.ssd").read_text()
        for old, new in replacements:
            assert old in text, old
            text = text.replace(old, new)
        (folder / "SystemStructure.ssd").write_text(text)
        for fmu in (product_system / "resources").glob("*.fmu"):
            (folder / "resources" / fmu.name).symlink_to(fmu)
        for name, path in (fmus or {}).items():
            target = folder / "resources" / name
            if target.exists() or target.is_symlink():
                target.unlink()
            shutil.copy(path, target)
        return folder
    return make


#: scenario inputs that put a 10 kg load 5 m off the platform at t = 0.05 s: the plant
#: discards that step (the end of a scenario with 1 ms steps)
LOAD_OFF_THE_PLATFORM = """
[[inputs]]
variable = "plant.payload_mass"
time = [0.0, 0.05]
value = [0.0, 10.0]
[[inputs]]
variable = "plant.payload_x"
time = [0.0]
value = [5.0]
"""


def write_scenario(folder: Path, name: str, text: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path
