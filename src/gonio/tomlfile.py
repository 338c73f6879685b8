"""Reading the TOML files gonio takes (materials, rigs, scenes), with one
clear error per way a file can fail. Values are parsed by :mod:`tomllib`,
never evaluated."""

from __future__ import annotations

import tomllib
from pathlib import Path

from gonio.errors import InputError

__all__ = ["read_toml"]


def read_toml(path: str | Path, kind: str, name: str | None = None) -> dict:
    """The parsed document of a ``kind`` file ("material", "rig", "scene");
    InputError naming ``name`` (default: the path) otherwise."""
    name = str(path) if name is None else name
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise InputError(name, f"no such file; give the path of a {kind} .toml file") from None
    except IsADirectoryError:
        raise InputError(name, f"is a directory; give the path of a {kind} .toml file") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(name, f"not valid TOML ({e})") from None
    except OSError as e:
        raise InputError(name, f"cannot be read ({e.strerror})") from None
