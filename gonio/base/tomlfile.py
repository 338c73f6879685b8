"""Reading the TOML files gonio takes (materials, rigs, scenes), with one
clear error per way a file can fail. Values are parsed by :mod:`tomllib`,
never evaluated."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from gonio.base.errors import InputError

__all__ = ["read_toml", "dumps_toml"]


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
    except UnicodeDecodeError as e:  # TOML is UTF-8 by definition (tomllib decodes the bytes itself)
        raise InputError(name, f"not a text file in UTF-8 (byte {e.start} is 0x{e.object[e.start]:02x}); save the "
                         f"{kind} file as UTF-8 TOML") from None
    except OSError as e:
        raise InputError(name, f"cannot be read ({e.strerror})") from None


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, int | float):
        return repr(v)
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def dumps_toml(doc: dict) -> str:
    """TOML text of a document of tables of scalars and lists, with one level
    of sub-tables (``[effects.NAME]``) — the shape of gonio's scene files."""
    lines = []
    for sec, table in doc.items():
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in table.items() if isinstance(v, dict)}
        if scalars or not subs:
            lines.append(f"[{sec}]")
            lines += [f"{k} = {_value(v)}" for k, v in scalars.items()]
        for name, sub in subs.items():
            lines.append(f"[{sec}.{name}]")
            lines += [f"{k} = {_value(v)}" for k, v in sub.items()]
    return "\n".join(lines) + "\n"
