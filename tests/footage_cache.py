"""Synthetic footage the tests read, rendered once per machine and kept in the cache folder
(as `app.cluster.runway.runway_stage` keeps the runway), while nothing that shapes it has
changed: the scenario, the body's saved bytes, the renderer's code and the versions of the
libraries it renders with. A change to any of them renders it again.

The tests only read what is kept (those that change footage copy it first). The renderer's
own tests (tests/test_synth.py and the rest) render afresh every run."""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
# The code a rendered frame depends on: the renderer, the scenarios' motions, the body's
# skinning, the cameras' projection.
RENDER_SOURCES = (
    *sorted((REPO / "estimator" / "synth").glob("*.py")),
    REPO / "app" / "synth.py",
    REPO / "estimator" / "body.py",
    REPO / "estimator" / "camera.py",
    REPO / "estimator" / "skeleton.py",
)


def footage_key(what: Any, body_file: Path) -> str:
    """The fingerprint of footage rendered from `what` with the body saved at `body_file`.
    `what` (JSON-able) holds everything else the render reads: the scenario, and the bytes
    of any file it names (a procedural scenario names none)."""
    import pyrender

    h = hashlib.sha256(json.dumps(what, sort_keys=True).encode())
    h.update(body_file.read_bytes())
    for path in RENDER_SOURCES:
        h.update(path.read_bytes())
    h.update(f"numpy {np.__version__} opencv {cv2.__version__} pyrender {pyrender.__version__}".encode())
    return h.hexdigest()


def kept_footage(cache_dir: Path, name: str, key: str, render: Callable[[Path], None]) -> Path:
    """The folder `cache_dir`/test-footage/`name`, rendered by `render(folder)` unless a
    folder with the same `key` is kept there. It is rendered into a temporary folder beside
    it and moved in whole, so an interrupted render leaves nothing that looks done."""
    root = cache_dir / "test-footage"
    folder = root / name
    stamp = folder / "footage.key"
    if stamp.is_file() and stamp.read_text() == key:
        return folder
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
    try:
        render(tmp)
        (tmp / "footage.key").write_text(key)
        shutil.rmtree(folder, ignore_errors=True)
        try:
            tmp.rename(folder)
        except OSError:  # another run moved its render in first: use that one
            if not (stamp.is_file() and stamp.read_text() == key):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder
