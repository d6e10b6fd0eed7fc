"""Deployment settings, read from the environment (prefix VFS_). The estimator never reads them."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Where the product keeps its files and how the service listens.

    Environment variables: VFS_CACHE_DIR, VFS_DATA_DIR, VFS_HOST, VFS_PORT, VFS_TOKEN.
    """

    model_config = SettingsConfigDict(env_prefix="VFS_")

    cache_dir: Path = Field(default=Path.home() / ".cache" / "vfs", description="built bodies, model data")
    data_dir: Path = Field(default=Path("data"), description="shows, footage, dictionaries")
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None


def get_settings() -> Settings:
    return Settings()
