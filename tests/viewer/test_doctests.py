"""The docstring examples of the viewer's core modules (and lut.shaders) run as tests."""
import doctest
import importlib

import pytest


@pytest.mark.parametrize("name", ["viewer.camera", "viewer.color", "viewer.shading", "viewer.scene",
                                  "lut.shaders"])
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0
