"""Fixtures shared by the test suite."""

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_addoption(parser):
    parser.addoption("--rig-port", default=None, metavar="URL",
                     help="a real GRBL board's serial port (or pyserial URL), for the tests marked hardware")
    parser.addoption("--rig-axes", default="X", metavar="LETTERS",
                     help="the board's axis letters the hardware tests may move a few degrees (default X)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--rig-port"):
        return
    skip = pytest.mark.skip(reason="needs a real controller: give --rig-port")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)
