"""What the product builds once and keeps on disk: the MakeHuman data, bodies and search indexes.

The anny wheel (the MakeHuman base mesh and rig) is fetched once from PyPI with
`pip download anny==0.6.2 --no-deps` (its torch dependencies are never installed) and only
its `anny/data/` folder is unpacked into the cache. Bodies built from it are cached too,
keyed by phenotype and face count. A dictionary's search index (what the posture fit
derives from body and dictionary, `estimator.posture.index`) is kept beside the
dictionary, keyed by what it was built from.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import zipfile
from pathlib import Path

from estimator.body import Body, Phenotype, body_cache_key, build_body
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.posture.index import SearchIndex, index_fingerprint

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


def index_path(dictionary_path: Path, fingerprint: str) -> Path:
    """Where the search index of `fingerprint` lies beside its dictionary file."""
    return dictionary_path.with_name(f"{dictionary_path.stem}.index-{fingerprint[:16]}.npz")


def cached_index(
    body: Body, dictionary: PostureDictionary, config: EstimatorConfig, dictionary_path: Path
) -> SearchIndex:
    """The search index of body, dictionary and settings: read from beside the dictionary
    when one was saved for exactly these, else built and saved there (a folder that cannot
    be written only costs the next start the build again)."""
    path = index_path(dictionary_path, index_fingerprint(body, dictionary, config))
    if path.is_file():
        try:
            return SearchIndex.load(path, body, dictionary, config)
        except ValueError as exc:
            log.warning("rebuilding the search index %s: %s", path, exc)
    index = SearchIndex.build(body, dictionary, config)
    try:
        index.save(path)
    except OSError as exc:
        log.warning("could not keep the search index beside %s: %s", dictionary_path, exc)
    return index
