"""The examples in the docstrings of the installed package run and are right."""

import doctest
import importlib
import pkgutil

import pytest

import drivers
import gonio
import simulator

MODULES = sorted(
    m.name
    for pkg in (gonio, drivers, simulator)
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
    if not m.name.endswith("__main__")
) + ["gonio", "drivers", "simulator"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
