"""Shared plumbing of the product's own files: versioned .npz archives and readable
validation errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError


def save_npz(path: str | Path, fmt: str, version: int, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Write arrays plus JSON metadata atomically (a half-written file never replaces a good one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    header = {"format": fmt, "version": version, **meta}
    payload: dict[str, Any] = {"meta": np.array(json.dumps(header)), **arrays}
    np.savez_compressed(tmp, **payload)
    tmp.replace(path)


def load_npz(path: str | Path, fmt: str, version: int, made_by: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by `save_npz`; errors say what the file is not and how to make one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{fmt} file {path} does not exist (make one with `{made_by}`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path} is not a {fmt} file written by `{made_by}`: {exc}") from exc
    if meta.get("format") != fmt or meta.get("version") != version:
        raise ValueError(
            f"{path}: file format {meta.get('format')} v{meta.get('version')} is not {fmt} v{version}; "
            f"rebuild it with `{made_by}`"
        )
    return meta, arrays


def describe_validation_error(where: str, what: str, exc: ValidationError) -> str:
    """One line per bad field, named by its path (e.g. `cameras.0.K: ...`)."""
    lines = [f"{where}: invalid {what}:"]
    for e in exc.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"  {loc}: {e['msg']}")
    return "\n".join(lines)
