"""gonio: BRDF acquisition and gonioreflectometer control.

Physics (pure numpy): :mod:`gonio.geometry`, :mod:`gonio.brdf`, :mod:`gonio.table`.
Application: :mod:`gonio.cli`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gonio")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
