"""Fixtures of the adaptive acquisition tests: the gold-ggx scene and its uninterrupted acquisition, the reference
that the stop, resume and repair modules compare with (adaptive_cases.py). The acquisition costs about 17 s of
compute, so it is made once for the whole test session — under xdist once for all the workers, in the folder
they share, under a lock the others wait on — and never changed (a test that damages it copies it first)."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

import pytest

from tests.gonio.studies.adaptive_cases import OPT
from tests.helpers import GONIO4_320, NOISY_SCENE


def _shared_root(tmp_path_factory) -> Path:
    """The session's folder that every xdist worker sees (each worker's basetemp is a folder in it); without
    xdist, the session's own basetemp."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session")
def adaptive_scene(tmp_path_factory) -> Path:
    """The gold-ggx scene with the nominal noise, in the shared folder (the reference records its path)."""
    root = _shared_root(tmp_path_factory) / "adaptive-scene"
    path = root / "scene.toml"
    text = NOISY_SCENE.format(seed=1, material="gold-ggx")
    with open(_shared_root(tmp_path_factory) / "adaptive-scene.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.is_file() or path.read_text() != text:
            root.mkdir(exist_ok=True)
            tmp = root / "scene.toml.tmp"
            tmp.write_text(text)
            tmp.replace(path)
    return path


@pytest.fixture(scope="session")
def adaptive_reference(tmp_path_factory, adaptive_scene):
    """A function that returns the uninterrupted acquisition's folder, made on the first call of the session
    (of any worker). A function, not the folder, so that a test which stops and resumes an acquisition of its
    own asks for it only when it compares: the other worker makes it meanwhile."""
    root = _shared_root(tmp_path_factory)
    out, done = root / "adaptive-reference" / "ad", root / "adaptive-reference.done"

    def reference() -> Path:
        if done.is_file():
            return out
        with open(root / "adaptive-reference.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not done.is_file():
                from gonio.rigs.rigfile import load_rig
                from gonio.studies.adaptiverun import run_adaptive

                shutil.rmtree(out.parent, ignore_errors=True)  # a worker that died making it
                out.parent.mkdir()
                rec = run_adaptive(load_rig(GONIO4_320), out, OPT, scene=str(adaptive_scene))
                assert len(rec["rounds"]) == 2 and "budget" in rec["stopped"]
                done.touch()
        return out

    return reference
