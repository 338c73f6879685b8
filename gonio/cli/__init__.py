"""The ``gonio`` command line."""

from gonio.cli.main import main

__all__ = ["main"]
