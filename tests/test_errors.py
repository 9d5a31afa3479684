"""One error hierarchy per layer: every exception class the tools define derives from
`cosim.errors.CosimError`, the plant's from `PlantError`, the controller's from
`ControllerError`, the FMUs' FMI layer's from `fmu_state.FmiLayerError`; input errors are
ValueErrors."""
from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys
from pathlib import Path

import pytest

import controller
import cosim
import plant
from controller.errors import ControllerError
from cosim.errors import CosimError, UsageError
from cosim.fmu import FmuError
from plant.errors import PlantError


def defined_exceptions(package: object) -> list[type]:
    """Exception classes defined in the package's modules (not imported ones)."""
    found = []
    for info in pkgutil.iter_modules(package.__path__):  # type: ignore[attr-defined]
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        for _, value in inspect.getmembers(module, inspect.isclass):
            if issubclass(value, BaseException) and value.__module__ == module.__name__:
                found.append(value)
    return found


@pytest.mark.parametrize("package, base", [(cosim, CosimError), (plant, PlantError),
                                           (controller, ControllerError)])
def test_every_error_a_package_defines_derives_from_its_base(package: object,
                                                             base: type) -> None:
    classes = defined_exceptions(package)
    assert len(classes) >= 3
    # the command line's Ctrl-C signal is flow control, not an error
    strays = [c.__qualname__ for c in classes if not issubclass(c, base)
              and c.__qualname__ != "Interrupted"]
    assert strays == []


def test_input_errors_are_value_errors_and_fmu_errors_runtime_errors() -> None:
    assert issubclass(UsageError, ValueError) and issubclass(PlantError, ValueError)
    assert issubclass(ControllerError, ValueError)
    assert issubclass(FmuError, RuntimeError) and not issubclass(FmuError, UsageError)


def test_every_error_of_the_fmi_layer_derives_from_its_base(monkeypatch) -> None:
    """The FMUs' own modules (bundled as top-level modules, so imported from fmus/; the
    build is not bundled)."""
    fmus = Path(__file__).resolve().parents[1] / "fmus"
    names = [path.stem for path in sorted(fmus.glob("*.py"))
             if path.stem not in ("__init__", "build_fmu")]
    before = set(sys.modules)
    monkeypatch.syspath_prepend(str(fmus))
    try:
        modules = [importlib.import_module(name) for name in names]
        base = sys.modules["fmu_state"].FmiLayerError
    finally:  # keep these top-level names free for the tests that load them otherwise
        for name in set(names) - before:
            sys.modules.pop(name, None)
    classes = [value for module in modules
               for _, value in inspect.getmembers(module, inspect.isclass)
               if issubclass(value, BaseException) and value.__module__ == module.__name__]
    assert {c.__qualname__ for c in classes} >= {"FmiLayerError", "StateError", "FmiError"}
    assert [c.__qualname__ for c in classes if not issubclass(c, base)] == []
