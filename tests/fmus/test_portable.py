"""FMUs that travel: what each FMU carries (its manifest, bytecode, a GUID of its content,
fixed zip entries), that it refuses damaged files, writes nothing where it runs and
loads on glibc 2.17 (fmus/build_fmu.py, fmus/maglev_boot.py)."""
from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import subprocess
import sys
import uuid
import zipfile
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path

import pytest
from elftools.elf.elffile import ELFFile
from lxml import etree

from tests.fmus.conftest import rewritten

pytestmark = pytest.mark.slow  # FMUs in other processes

#: what fmus/build_fmu.py leaves out of the manifest (and why, there)
UNLISTED = {"modelDescription.xml", "resources/guid.txt", "resources/manifest.json",
            "resources/python.txt"}
GUID_NAMESPACE = uuid.UUID("5a0d1e4c-8f1b-4b8e-9c61-6d61676c6576")  # build_fmu's


@pytest.fixture(params=["MaglevPlant", "MaglevController"])
def fmu(request, plant_fmu, controller_fmu) -> Path:
    return plant_fmu if request.param == "MaglevPlant" else controller_fmu


def entries(fmu: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(fmu) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def test_the_manifest_lists_every_file_and_the_guid_is_derived_from_it(fmu) -> None:
    files = entries(fmu)
    manifest = json.loads(files["resources/manifest.json"])["files"]
    assert set(manifest) == set(files) - UNLISTED
    for name, expected in manifest.items():
        assert expected == {"size": len(files[name]),
                            "sha256": hashlib.sha256(files[name]).hexdigest()}, name
    description = etree.fromstring(files["modelDescription.xml"])
    guid = description.get("guid")
    assert files["resources/guid.txt"].decode().strip() == guid
    description.set("guid", "")
    unsealed = etree.tostring(description, xml_declaration=True, encoding="UTF-8",
                              pretty_print=True)
    digest = hashlib.sha256(files["resources/manifest.json"] + unsealed).hexdigest()
    assert guid == "{%s}" % uuid.uuid5(GUID_NAMESPACE, digest)
    assert "generationDateAndTime" not in description.attrib


def test_entries_have_a_fixed_order_and_time_and_the_native_step_and_bytecode_are_inside(
        fmu) -> None:
    with zipfile.ZipFile(fmu) as archive:
        infos = archive.infolist()
    names = [i.filename for i in infos]
    assert names == sorted(names)
    assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    stem = "plant_native" if "Plant" in fmu.name else "controller_native"
    assert f"binaries/linux64/{stem}_ahead{EXTENSION_SUFFIXES[0]}" in names
    tag = sys.implementation.cache_tag
    sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
    for source in sources:
        folder, _, file = source.rpartition("/")
        assert f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc" in names, source
    requirements = entries(fmu)["resources/requirements.txt"].decode()
    assert "numba" not in requirements and "numpy" in requirements


def test_the_binary_asks_for_glibc_2_17_at_most_and_links_libdl(fmu, tmp_path) -> None:
    """glibc 2.34 moved dlopen, dlsym, dlerror and pthread_once into libc under new
    versions; the binary asks for the old ones, which glibc 2.17 (manylinux2014) has in
    libdl and libpthread."""
    binary = tmp_path / "binary.so"
    binary.write_bytes(entries(fmu)[f"binaries/linux64/{fmu.stem}.so"])
    with binary.open("rb") as file:
        elf = ELFFile(file)
        needed = [tag.needed for tag in elf.get_section_by_name(".dynamic").iter_tags()
                  if tag.entry.d_tag == "DT_NEEDED"]
        versions = {auxiliary.name for _, auxiliaries
                    in elf.get_section_by_name(".gnu.version_r").iter_versions()
                    for auxiliary in auxiliaries}
    assert {"libdl.so.2", "libpthread.so.0", "libc.so.6"} <= set(needed)
    glibc = [tuple(int(p) for p in v.split("_")[1].split(".")) for v in versions
             if v.startswith("GLIBC_")]
    assert glibc and max(glibc) <= (2, 17), sorted(versions)
    assert not any(n.startswith("libpython") for n in needed)  # it borrows the host's


RUN = """
import json, sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
folder, fmu = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=
                  md.coSimulation.modelIdentifier, instanceName="ro")
slave.instantiate(loggingOn=True)  # fmpy prints the FMU's log
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode(); slave.exitInitializationMode()
for k in range(300):
    slave.doStep(k * 1e-3, 1e-3)
slave.terminate(); slave.freeInstance()
print(json.dumps({"numba": "numba" in sys.modules}))
"""


def listing(folder: Path) -> dict[str, tuple[int, float]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime)
            for p in folder.rglob("*")}


def test_an_fmu_in_a_read_only_folder_writes_nothing_and_imports_no_numba(fmu,
                                                                          tmp_path) -> None:
    """The unpacked FMU read-only, HOME and XDG_CACHE_HOME empty: 300 steps, and neither
    folder changed (this checks the listing: root would be allowed to write)."""
    folder, home = tmp_path / "unpacked", tmp_path / "home"
    home.mkdir()
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    for path in [folder, *folder.rglob("*")]:
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    before = listing(folder)
    env = {**os.environ, "HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache")}
    done = subprocess.run([sys.executable, "-c", RUN, str(folder), str(fmu)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.splitlines()[-1]) == {"numba": False}
    assert "plain Python" not in done.stdout  # the native steps loaded, from there
    (taken,) = re.findall(r"(\d+) of 300 doSteps were taken", done.stdout)
    assert int(taken) > 0
    assert listing(folder) == before
    assert list(home.iterdir()) == []


INSTANTIATE = """
import sys
from cosim.fmu import Component, FmuError
c = Component(sys.argv[1], "damaged")
try:
    c.instantiate()
except FmuError as error:
    print(error)
"""


@pytest.mark.parametrize("damage", ["cut short", "missing"])
def test_a_damaged_file_of_its_code_is_refused_by_name(plant_fmu, damage, tmp_path) -> None:
    def change(files: dict[str, bytes]) -> None:
        if damage == "missing":
            del files["resources/plant/model.py"]
        else:
            files["resources/plant/model.py"] = files["resources/plant/model.py"][:1000]

    damaged = rewritten(plant_fmu, tmp_path / "MaglevPlant.fmu", change)
    done = subprocess.run([sys.executable, "-c", INSTANTIATE, str(damaged)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "fmi2Instantiate returned" in done.stdout
    assert "the FMU is damaged, unpack it again: resources/plant/model.py" in done.stdout
