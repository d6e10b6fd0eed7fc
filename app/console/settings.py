"""Deployment settings, read from the environment (prefix VFS_). The estimator never reads them."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.console.uploads import UploadLimits


class Settings(BaseSettings):
    """Where the product keeps its files and how the service listens.

    Environment variables: VFS_CACHE_DIR, VFS_DATA_DIR, VFS_DATABASE, VFS_HOST, VFS_PORT,
    VFS_VIEWER_PORT, VFS_TOKEN, VFS_NO_TOKEN, VFS_ALLOWED_HOSTS, VFS_SOURCE_ROOTS,
    VFS_LIVE_SOURCES, VFS_UPLOAD_MB, VFS_UPLOAD_UNPACKED_MB, VFS_UPLOAD_FILES.
    """

    model_config = SettingsConfigDict(env_prefix="VFS_")

    cache_dir: Path = Field(default=Path.home() / ".cache" / "vfs", description="built bodies, model data")
    data_dir: Path = Field(default=Path("data"), description="shows, footage, dictionaries")
    database: Path | None = Field(default=None, description="SQLite file; default: <data_dir>/vfs.sqlite")
    host: str = Field(default="127.0.0.1", description="address the console listens on")
    port: int = Field(default=8000, ge=1, le=65535, description="REST API, dashboard and /ws/pose")
    viewer_port: int = Field(default=8080, ge=1, le=65535, description="the viser 3D view")
    token: str | None = Field(
        default=None,
        description="bearer token for every route, the stream and the 3D view; unset: `vfs serve` uses the one "
        "it generated in <data_dir>/console-token",
    )
    no_token: bool = Field(
        default=False, description="run without a token (loopback only): any local user may then run shows"
    )
    allowed_hosts: str = Field(
        default="",
        description="comma-separated host names the console answers to beside its addresses, localhost and the "
        "machine's own name (for a reverse proxy or a DNS name)",
    )

    source_roots: str = Field(
        default="",
        description="comma-separated folders a recorded show's footage may lie in, beside the data folder and the "
        "cache",
    )
    live_sources: str = Field(
        default="",
        description="comma-separated stream URLs a live show may open beside device indices; * allows any",
    )
    cluster: str | None = Field(
        default=None,
        min_length=1,
        description="run every show's camera workers and fitter on a Ray cluster: 'auto' (a local one) or the "
        "address of one started with `ray start --head` (docs/cluster.md); unset: this machine alone, no Ray",
    )
    upload_mb: int = Field(default=1024, ge=1, le=1 << 20, description="largest upload (a zip or the BVH files)")
    upload_unpacked_mb: int = Field(default=4096, ge=1, le=1 << 20, description="largest unpacked zip upload")
    upload_files: int = Field(default=5000, ge=1, le=10**6, description="most files in one upload")

    @property
    def upload_limits(self) -> UploadLimits:
        return UploadLimits(self.upload_mb << 20, self.upload_unpacked_mb << 20, self.upload_files)

    @property
    def source_root_paths(self) -> list[Path]:
        extra = [Path(p.strip()) for p in self.source_roots.split(",") if p.strip()]
        return [self.data_dir, self.cache_dir, *extra]

    @property
    def live_source_list(self) -> list[str]:
        return [u.strip() for u in self.live_sources.split(",") if u.strip()]

    @property
    def host_names(self) -> list[str]:
        return [h.strip() for h in self.allowed_hosts.split(",") if h.strip()]

    @property
    def db_path(self) -> Path:
        return self.database or self.data_dir / "vfs.sqlite"


def get_settings() -> Settings:
    return Settings()
