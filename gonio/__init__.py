"""gonio: BRDF acquisition and gonioreflectometer control.

One subpackage per stage of the flow, each importing only those below it
(checked by import-linter, ``[tool.importlinter]`` in pyproject.toml)::

    cli           the ``gonio`` command: argument parsing and printing
    studies       demo, trade-off, comparison
    calibration   camera, pose, light, radiometric, white reference
    reduction     raw → linear → HDR merge → BRDF → bins
    acquisition   planner (pure), engine (drives devices), run directory
    rigs          rig files, kinematics, opening a rig, scenes, calibration documents
    physics       geometry, BRDF models and materials, tables
    base          errors, atomic files, TOML
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gonio")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
