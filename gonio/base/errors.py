"""The errors gonio raises for bad input.

Every error names what is wrong, where (the file and the field), and what was
expected, in one line, so that the command line can print it as it is and exit
with status 2 without a traceback.
"""

from __future__ import annotations

__all__ = ["GonioError", "InputError"]


class GonioError(Exception):
    """Base class of every error gonio raises on purpose."""


class InputError(GonioError, ValueError):
    """Bad input: a malformed file, an unknown key, a value out of range.

    Parameters
    ----------
    source : the file (or "<mapping>") the input came from
    message : what is wrong and what is expected
    field : the offending field, e.g. "[material].alpha", if there is one
    """

    def __init__(self, source: str, message: str, field: str | None = None):
        self.source = str(source)
        self.field = field
        self.message = message
        where = f"{self.source}: {field}: " if field else f"{self.source}: "
        super().__init__(where + message)
