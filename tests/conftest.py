"""Shared fixtures. Tests that need ../shared/data skip with a clear reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.schedule import passive_openmp_threads

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
passive_openmp_threads()  # as `vfs` runs: numba's OpenMP threads sleep between loops

REPO = Path(__file__).resolve().parent.parent
SHARED_MOCAP = REPO.parent / "shared" / "data" / "mocap"


def shared_bvh_files() -> list[Path]:
    return sorted(SHARED_MOCAP.rglob("*.bvh")) if SHARED_MOCAP.is_dir() else []


needs_shared = pytest.mark.skipif(
    not SHARED_MOCAP.is_dir(),
    reason=f"real mocap data not found at {SHARED_MOCAP} (only developers and CI have it)",
)


SHARED_REHEARSALS = REPO.parent / "shared" / "data" / "rehearsals" / "bandai-namco-2-normal"

needs_rehearsals = pytest.mark.skipif(
    not SHARED_REHEARSALS.is_dir(),
    reason=f"the rehearsal takes not found at {SHARED_REHEARSALS} (only developers and CI have them)",
)


def _osmesa_available() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None or os.environ.get("PYOPENGL_PLATFORM") == "egl"


needs_gl = pytest.mark.skipif(not _osmesa_available(), reason="libOSMesa not installed (apt-get install libosmesa6)")


@pytest.fixture(scope="session", autouse=True)
def test_footage_allowed(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The tests' stages lie in pytest's temporary folders: allowed as an operator allows a
    footage folder (VFS_SOURCE_ROOTS), for the console in-process and `vfs serve` children."""
    os.environ["VFS_SOURCE_ROOTS"] = str(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def body():
    """The default body, built once per machine (downloads the anny wheel's data once)."""
    from app.cache import cached_body
    from app.console.settings import get_settings
    from estimator.body import Phenotype

    b, _ = cached_body(get_settings().cache_dir, Phenotype())
    return b


@pytest.fixture(scope="session")
def console_stage(body, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """The console tests' stage (tests/console_env.py), its footage rendered once per machine
    (tests/footage_cache.py): the tests only read it (those that change footage copy it
    first)."""
    from app.console.settings import get_settings
    from tests.console_env import build_stage

    return build_stage(body, tmp_path_factory.mktemp("console_stage"), get_settings().cache_dir)
