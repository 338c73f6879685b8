"""The import contracts of pyproject.toml, checked at run time.

``lint-imports`` checks them statically, module by module. It does not count
against a module what importing it runs on the way: importing
``gonio.rigs.kinematics`` runs ``gonio/rigs/__init__.py`` first, so an import
added there would reach the simulator through a module it may use, and keep
every contract. Here each contract's source packages are imported, every
module of them, in a fresh interpreter, and the modules that got loaded are
checked against what the contract forbids.
"""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

CONTRACTS = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["tool"]["importlinter"]

PROBE = """
import importlib, json, pkgutil, sys
for name in sys.argv[1:]:
    pkg = importlib.import_module(name)
    for m in pkgutil.walk_packages(getattr(pkg, "__path__", []), name + "."):
        if not m.name.endswith("__main__"):
            importlib.import_module(m.name)
print(json.dumps(sorted(sys.modules)))
"""


def _cases():
    for c in CONTRACTS["contracts"]:
        if c["type"] == "forbidden":
            yield pytest.param(c["source_modules"], c["forbidden_modules"], id=c["name"])
        elif c["type"] == "layers":
            layers = c["layers"]
            for i, layer in enumerate(layers[1:], start=1):
                yield pytest.param([layer], layers[:i], id=f"{layer} below {layers[i - 1]}")


def loaded_by(modules):
    """The modules loaded by importing ``modules`` and all their submodules, in
    a fresh interpreter that does not see the checkout (-P)."""
    r = subprocess.run([sys.executable, "-P", "-c", PROBE, *modules], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("sources, forbidden", list(_cases()))
def test_importing_a_package_loads_nothing_it_may_not_import(sources, forbidden):
    loaded = loaded_by(sources)
    bad = [m for m in loaded if any(m == f or m.startswith(f + ".") for f in forbidden)]
    assert not bad, f"importing {', '.join(sources)} loads {', '.join(bad[:5])}"


def test_the_probe_sees_what_an_import_loads():
    # the check above would pass on a probe that loaded nothing
    loaded = loaded_by(["gonio.cli.main"])
    assert "gonio.acquisition.engine" in loaded and "gonio.physics.geometry" in loaded
