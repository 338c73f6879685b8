"""Fixtures shared by the test suite, and the check that it tests the installed distribution."""

import importlib
import json
import os
from importlib.metadata import distributions
from pathlib import Path

import numpy as np
import pytest

PACKAGES = ("gonio", "drivers", "simulator")

# The suite runs one pytest-xdist worker per core, and numba's parallel loops a thread per core in each: on two
# cores, four threads. OpenMP's threads spin after each parallel loop (its default wait policy), on cycles the
# other worker needs; sleeping instead took a fifth off the suite's heavy modules (decision 0041). Set here, in
# the controller's conftest, before the workers and the tests' subprocesses start: they inherit it. A policy
# set outside the suite wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# glibc gives a freed array of more than 32 MB (one statistic of a MERL-size table is 35 MB) back to the system,
# and the next one is faulted in and zeroed again: a fifth of the suite's CPU was the kernel's. The workers keep
# up to 1 GiB of freed memory for reuse instead (decision 0041; the same setting-outside-wins rule).
for _name, _value in (("MALLOC_MMAP_THRESHOLD_", 2**30), ("MALLOC_TRIM_THRESHOLD_", 2**30),
                      ("MALLOC_TOP_PAD_", 2**27)):
    os.environ.setdefault(_name, str(_value))


def _installed(root: Path) -> tuple[bool, bool]:
    """(installed, editable): whether pip installed gonio (its metadata lies
    outside the checkout: a build leaves gonio.egg-info in it), and whether as
    a development install of this checkout (pip install -e), whose imports
    resolve to the checkout by design."""
    installed = editable = False
    for dist in distributions(name="gonio"):
        if Path(dist.locate_file("")).resolve() == root:
            continue
        installed = True
        url = json.loads(dist.read_text("direct_url.json") or "{}")
        if url.get("dir_info", {}).get("editable") and url.get("url") == root.as_uri():
            editable = True
    return installed, editable


def pytest_sessionstart(session):
    """The suite tests what pip installed, not the checkout beside it: a module
    left out of the package list or a data file missing from the package data
    must fail here, as it would on a user's machine (decision 0018). The
    packages sit at the repository's root, so an import from the working
    directory (``python -m pytest`` puts it first on sys.path) would shadow the
    installed ones and hide exactly those mistakes."""
    root = Path(session.config.rootpath).resolve()
    installed, editable = _installed(root)
    if not installed:
        raise pytest.UsageError("gonio is not installed: pip install '.[test]' (the suite tests the installed "
                                "package)")
    if editable:
        return
    for name in PACKAGES:
        path = Path(importlib.import_module(name).__file__).resolve()
        # the checkout's own copy is ROOT/NAME/…; a virtual environment inside the checkout
        # (the README's `.venv`) installs to ROOT/.venv/…/site-packages/NAME, which is the installed one
        if (root / name) in path.parents:
            raise pytest.UsageError(f"the tests would import {name} from the checkout ({path}), not the installed "
                                    "package: run `pytest` or `python -P -m pytest` (not `python -m pytest`, which "
                                    "puts the working directory first on sys.path)")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_addoption(parser):
    parser.addoption("--rig-port", default=None, metavar="URL",
                     help="a real GRBL board's serial port (or pyserial URL), for the tests marked hardware")
    parser.addoption("--rig-axes", default="X", metavar="LETTERS",
                     help="the board's axis letters the hardware tests may move a few degrees (default X)")


def pytest_collection_modifyitems(config, items):
    _longest_first(items)
    if config.getoption("--rig-port"):
        return
    skip = pytest.mark.skip(reason="needs a real controller: give --rig-port")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


def _longest_first(items) -> None:
    """The modules with the most end-to-end (slow-marked) tests first, the others after in their order: xdist
    deals whole modules to the workers (--dist loadscope) in this order, and the heaviest dealt last kept one
    worker busy while the other had nothing left (the longest-first rule of scheduling). Every worker sorts
    the same collection the same way, as xdist requires."""
    modules: dict[str, list] = {}
    for item in items:
        modules.setdefault(item.nodeid.split("::")[0], []).append(item)
    weight = {m: sum("slow" in i.keywords for i in its) for m, its in modules.items()}
    order = sorted(modules, key=lambda m: -weight[m])  # stable: ties keep the collection's order
    items[:] = [i for m in order for i in modules[m]]
