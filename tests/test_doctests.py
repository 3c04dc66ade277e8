"""Every docstring example of the package runs (modules with their own doctest test excepted)."""

import doctest
import importlib
import pkgutil

import pytest

import textile_mjx

# doctested by their own test modules (test_scene, test_costs_api, test_clearance)
COVERED = {"textile_mjx.scene", "textile_mjx.native", "textile_mjx.collision.arm",
           "textile_mjx.collision.broad", "textile_mjx.collision.certified",
           "textile_mjx.collision.sdf"}
MODULES = sorted(
    m.name for m in pkgutil.walk_packages(textile_mjx.__path__, "textile_mjx.")
    if m.name not in COVERED and not m.name.startswith("textile_mjx.costs")
    and not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name))
    assert result.failed == 0
