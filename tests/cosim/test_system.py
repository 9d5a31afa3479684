"""The SSP system file: read with fmpy.ssp, connections checked before anything runs."""
import shutil

import pytest

import cosim.system
from cosim.fmu import Component
from cosim.system import SystemFileError, check_connections, load_system
from tests.cosim.conftest import interface_links


def test_product_system_is_plant_then_controller(product_system) -> None:
    system = load_system(product_system)
    assert [c.name for c in system.components] == ["plant", "controller"]
    assert system.component("controller").parameters["Ts"] == "0.001"
    links = {str(c) for c in system.connections}
    assert links == interface_links()
    assert "plant.d_meas[3] -> controller.d_meas[3]" in links
    assert "controller.comm[4] -> plant.comm[4]" in links


def check(folder) -> None:
    system = load_system(folder)
    components = {c.name: Component(c.source, c.name) for c in system.components}
    try:
        check_connections(system, components)
    finally:
        for c in components.values():
            c.terminate_and_free()


CONNECTION = ('startElement="plant" startConnector="x_meas" endElement="controller" '
              'endConnector="x_meas"')


@pytest.mark.parametrize("new, message", [
    ('startElement="plant" startConnector="x_mess" endElement="controller" endConnector="x_meas"',
     r"plant.x_mess -> controller.x_meas: plant has no variable 'x_mess'"),
    ('startElement="controller" startConnector="x_ref" endElement="plant" endConnector="payload_x"',
     r"controller.x_ref -> plant.payload_x: must go from an output to an input"),
    ('startElement="plant" startConnector="contact" endElement="controller" endConnector="x_meas"',
     r"plant.contact -> controller.x_meas: types differ \(Boolean -> Real\)"),
    ('startElement="plant" startConnector="v_x" endElement="controller" endConnector="x_meas"',
     r"plant.v_x -> controller.x_meas: units differ \('m/s' -> 'm'\)"),
    ('startElement="plant" startConnector="x" endElement="controller" endConnector="d_meas[1]"',
     r"both feed the same input"),
])
def test_bad_connections_name_both_ends(system_copy, new: str, message: str) -> None:
    with pytest.raises(SystemFileError, match=message):
        check(system_copy((CONNECTION, new)))


def test_malformed_system_file(system_copy) -> None:
    folder = system_copy(("</ssd:Connections>", "</ssd:Connectionz>"))
    with pytest.raises(SystemFileError, match="not a valid SSP 1.0 system file"):
        load_system(folder)


def test_unknown_component_in_a_connection(system_copy) -> None:
    folder = system_copy(('endElement="controller" endConnector="x_meas"',
                          'endElement="ctrl" endConnector="x_meas"'))
    with pytest.raises(SystemFileError, match="unknown component 'ctrl'"):
        load_system(folder)


def test_archive_and_ssd_file_work_too(product_system, tmp_path) -> None:
    import zipfile
    archive = tmp_path / "maglev.ssp"
    with zipfile.ZipFile(archive, "w") as z:
        z.write(product_system / "SystemStructure.ssd", "SystemStructure.ssd")
        for fmu in (product_system / "resources").glob("*.fmu"):
            z.write(fmu, f"resources/{fmu.name}")
    for path in (archive, product_system / "SystemStructure.ssd"):
        system = load_system(path)
        assert all(c.source.is_file() for c in system.components)


def test_the_product_system_without_its_fmus_says_how_to_build_them(tmp_path,
                                                                    monkeypatch) -> None:
    """An installed package before `maglev build-fmus`: the product's system file, no FMUs."""
    folder = tmp_path / "system"
    folder.mkdir()
    shutil.copy(cosim.system.PRODUCT_SYSTEM / "SystemStructure.ssd", folder)
    monkeypatch.setattr(cosim.system, "PRODUCT_SYSTEM", folder)
    with pytest.raises(SystemFileError, match=r"the product's FMUs are not built here "
                       r"\(MaglevPlant.fmu, MaglevController.fmu missing .*`maglev build-fmus`"):
        load_system(folder)
