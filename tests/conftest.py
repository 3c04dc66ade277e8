"""Fixtures shared by the test modules."""

import pytest

from textile_mjx import scene


@pytest.fixture(scope="session")
def cell():
    """The loaded textile cell (``scene.load_scene`` is cached, so this is one object)."""
    return scene.load_scene()
