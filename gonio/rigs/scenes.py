"""Scene files as the application handles them: a simulated rig's scene (its
material, sensor, light and effects; the simulator's :mod:`simulator.scene`
validates and renders them) read for its true material, or copied with another
material — the white reference, the ChArUco board, the mirror — for the
calibrations, the demo and the studies."""

from __future__ import annotations

from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.tomlfile import dumps_toml, read_toml
from gonio.physics.brdf import load_material, resolve_material

__all__ = ["resolve_scene", "scene_arg", "scene_material", "scene_variant"]


def scene_arg(text: str) -> str:
    """A ``--scene`` argument: a bundled scene's name (``sim:NAME``) as its file's path, any other text unchanged
    (the command checks the file, as before). An unknown bundled name is refused by argparse with the bundled
    ones named."""
    import argparse

    if not str(text).startswith("sim:"):
        return text
    try:
        return str(resolve_scene(text))
    except InputError as e:
        raise argparse.ArgumentTypeError(e.message) from None


def resolve_scene(spec: str) -> Path:
    """A scene file: ``sim:NAME`` for a bundled one (``gonio/data/rigs/NAME-scene.toml``: sim:gonio4-aniso,
    sim:gonio4-misaligned, ...), else a path; InputError naming the bundled ones where neither exists."""
    root = Path(__file__).resolve().parent.parent / "data" / "rigs"
    if str(spec).startswith("sim:"):
        path = root / f"{str(spec)[4:]}-scene.toml"
        if not path.is_file():
            known = sorted("sim:" + p.name[: -len("-scene.toml")] for p in root.glob("*-scene.toml"))
            raise InputError(str(spec), f"no bundled scene of that name; bundled: {', '.join(known)}")
        return path
    path = Path(spec)
    if not path.is_file():
        raise InputError(str(spec), "no such scene file" if not path.exists() else "not a file")
    return path


def scene_material(scene_path: Path):
    """The true material of a simulated scene (its [material] table or [scene].material)."""
    doc = read_toml(scene_path, "scene")
    if "material" in doc:
        return load_material({"material": doc["material"]}, name=str(scene_path)), doc["material"].get("name", "inline")
    spec = doc.get("scene", {}).get("material")
    cand = scene_path.parent / str(spec)
    path = cand if cand.is_file() else resolve_material(spec)
    return load_material(path), Path(path).stem


def scene_variant(src: Path, path: Path, material, noise: bool = False) -> Path:
    """Write a copy of scene ``src`` (its sensor, light and effects) with another
    material — an inline material table (dict) or a material file's path — and,
    with ``noise``, shot and read noise at least. Returns ``path``."""
    doc = read_toml(src, "scene")
    # a scene is tables of values, with one level of sub-tables ([effects.NAME]); anything else is refused
    # here, before it is rewritten (the simulator's reader names unknown keys when the rig opens the copy)
    for sec, table in doc.items():
        if not isinstance(table, dict):
            raise InputError(str(src), f"a scene holds tables ([scene], [light], [effects.NAME], …); {sec!r} is a "
                             "value", field=sec)
        for key, v in table.items():
            if isinstance(v, dict) and any(isinstance(x, dict) for x in v.values()):
                raise InputError(str(src), "tables nest one level deep in a scene ([effects.NAME])",
                                 field=f"[{sec}.{key}]")
            if isinstance(v, dict) and not v and sec != "effects":
                raise InputError(str(src), "an empty inline table is not a value a scene takes", field=f"[{sec}].{key}")
    doc.setdefault("scene", {}).pop("material", None)
    doc.pop("material", None)
    if isinstance(material, dict):
        doc["material"] = dict(material)
    else:
        doc["scene"]["material"] = str(Path(material).resolve())
    if noise:
        effects = doc.setdefault("effects", {})
        effects.setdefault("shot_noise", {})
        effects.setdefault("read_noise", {"sigma_e": 3.0})
    path.write_text(dumps_toml(doc))
    return path
