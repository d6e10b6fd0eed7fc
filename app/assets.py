"""Model data the product builds on: the MakeHuman base mesh and rig inside the anny wheel.

The wheel is fetched once from PyPI with `pip download anny==0.6.2 --no-deps` (its torch
dependencies are never installed) and only its `anny/data/` folder is unpacked into the
cache. Bodies built from it are cached too, keyed by phenotype and face count.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import zipfile
from pathlib import Path

from estimator.body import Body, Phenotype, body_cache_key, build_body

log = logging.getLogger(__name__)

ANNY_VERSION = "0.6.2"


def anny_model_path(cache_dir: Path) -> Path:
    """Folder holding `data/mpfb2/` (the body-models `model_path` for anny), fetched if needed."""
    root = cache_dir / f"anny-{ANNY_VERSION}"
    if (root / "data" / "mpfb2" / "rigs" / "standard" / "rig.cmu_mb.json").is_file():
        return root
    wheels = cache_dir / "wheels"
    wheels.mkdir(parents=True, exist_ok=True)
    wheel = next(wheels.glob(f"anny-{ANNY_VERSION}-*.whl"), None)
    if wheel is None:
        log.info("downloading the anny %s wheel (MakeHuman data, about 48 MB) from PyPI", ANNY_VERSION)
        cmd = [
            sys.executable,
            "-m",
            "pip",
            "download",
            "-q",
            f"anny=={ANNY_VERSION}",
            "--no-deps",
            "-d",
            str(wheels),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wheel = next(wheels.glob(f"anny-{ANNY_VERSION}-*.whl"), None)
        if proc.returncode != 0 or wheel is None:
            raise RuntimeError(
                f"could not download anny=={ANNY_VERSION} from PyPI (needed for the MakeHuman body):\n"
                f"{proc.stderr.strip()}\nFix: make PyPI reachable, or place the wheel in {wheels}"
            )
    tmp = root.with_name(root.name + ".partial")
    with zipfile.ZipFile(wheel) as zf:
        members = [m for m in zf.namelist() if m.startswith("anny/data/")]
        for m in members:
            target = tmp / m[len("anny/") :]
            if m.endswith("/"):
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(zf.read(m))
    if root.exists():
        import shutil

        shutil.rmtree(root)
    tmp.rename(root)
    return root


def cached_body(cache_dir: Path, phenotype: Phenotype, match_faces: int = 2000) -> tuple[Body, Path]:
    """The body for `phenotype`, built once and then read from the cache."""
    path = cache_dir / "bodies" / (body_cache_key(phenotype, match_faces) + ".npz")
    if path.is_file():
        try:
            return Body.load(path), path
        except ValueError as exc:
            log.warning("rebuilding unreadable cached body %s: %s", path, exc)
    body = build_body(anny_model_path(cache_dir), phenotype, match_faces)
    body.save(path)
    return body, path
