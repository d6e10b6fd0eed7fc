"""Estimator profiles: named, versioned estimator settings a show or a batch run chooses.

A profile is a YAML file in `configs/profiles/` (the built-in ones: `paper`, the paper's
method and values; `best`, the settings with the fewest failure frames measured) or the
console's data folder (`$VFS_DATA_DIR/profiles/`, the operator's own). Its `profile:` block
names its version and says in one line what it is; the rest are estimator settings
(estimator/config.py), the unnamed ones at their defaults:

    profile: {version: 1, description: "the paper's method and values"}
    search: {similarity: iou}

`vfs estimate --profile`, `vfs evaluate-suite --profile`, `POST /api/shows` and the
dashboard's "New show" form all take these names; a user's own YAML file works wherever a
name does (`--profile my.yaml`, or `--config my.yaml`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from estimator.config import EstimatorConfig
from estimator.fileformat import describe_validation_error

#: The built-in profiles, shipped with the product.
PROFILES_DIR = Path(__file__).resolve().parents[1] / "configs" / "profiles"

#: What a profile is called when a run is given a config file or body without a name.
CUSTOM = "custom"

#: A profile name: what a file in a profiles folder may be called.
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_-]{0,39}$")


class ProfileInfo(BaseModel):
    """A profile's `profile:` block."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    version: int = Field(1, ge=1, description="raised whenever the profile's settings change")
    description: str = Field(min_length=1, max_length=200, description="one line: what the profile is for")


class _ProfileBlock(BaseModel):
    """The block as it stands in a file, so that errors name `profile.<field>`."""

    profile: ProfileInfo


@dataclass(frozen=True)
class Profile:
    """A named estimator configuration: name, version, one-line description, the settings,
    and the file it came from (None for a config body given over the API)."""

    name: str
    version: int
    description: str
    config: EstimatorConfig
    path: Path | None = None

    def summary(self) -> dict[str, Any]:
        """What a show's status and record say of the profile it runs."""
        return {"name": self.name, "version": self.version, "description": self.description}


class ProfileError(ValueError):
    """An unknown profile name or an invalid profile file; names which and how to fix it."""


def _folders(extra: Path | None) -> list[Path]:
    return [PROFILES_DIR] + ([extra] if extra is not None else [])


def profile_names(extra: Path | None = None) -> list[str]:
    """Names of the built-in profiles and of those in `extra` (a folder), sorted."""
    names = {p.stem for folder in _folders(extra) if folder.is_dir() for p in folder.glob("*.yaml")}
    return sorted(n for n in names if NAME_PATTERN.match(n))


def profile_from_data(name: str, data: Any, where: str, path: Path | None = None) -> Profile:
    """A profile from parsed YAML or a JSON body: an optional `profile:` block and settings."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ProfileError(f"{where}: a profile is a mapping of settings, got {type(data).__name__}")
    body = dict(data)
    info_data = body.pop("profile", None)
    try:
        info = _ProfileBlock.model_validate({"profile": info_data or {"description": f"settings of {where}"}}).profile
    except ValidationError as exc:
        raise ProfileError(describe_validation_error(where, "profile block", exc)) from None
    try:
        config = EstimatorConfig.model_validate(body)
    except ValidationError as exc:
        raise ProfileError(describe_validation_error(where, "estimator config", exc)) from None
    return Profile(name, info.version, info.description, config, path)


def load_profile_file(path: Path, name: str | None = None) -> Profile:
    """A profile from a YAML file (a user's own: named after the file unless `name`)."""
    if not path.is_file():
        raise ProfileError(f"profile file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML: {exc}") from None
    return profile_from_data(name or path.stem, data, str(path), path)


def load_profile(name_or_path: str, extra: Path | None = None) -> Profile:
    """The profile called `name_or_path` (built-in first, then `extra`'s), or, where it names
    a YAML file, the profile in that file. ProfileError lists the known names."""
    for folder in _folders(extra):
        path = folder / f"{name_or_path}.yaml"
        if NAME_PATTERN.match(name_or_path) and path.is_file():
            return load_profile_file(path, name_or_path)
    given = Path(name_or_path)
    if given.suffix in (".yaml", ".yml") or given.is_file():
        return load_profile_file(given)
    raise ProfileError(
        f"no profile named {name_or_path!r}; known: {', '.join(profile_names(extra))} (or give a YAML file's path)"
    )


def list_profiles(extra: Path | None = None) -> list[Profile]:
    """Every profile `profile_names` lists, loaded (an invalid one raises ProfileError)."""
    return [load_profile(n, extra) for n in profile_names(extra)]


def chosen_profile(profile: str | None, config: Path | None) -> Profile:
    """What a batch command runs: `--profile NAME|FILE`, or `--config FILE` (a profile
    called after the file), or neither (the paper profile). Both given: ProfileError."""
    if profile is not None and config is not None:
        raise ProfileError("give --profile or --config, not both (a profile is a config with a name)")
    if config is not None:
        return load_profile_file(config)
    return load_profile(profile or "paper")
