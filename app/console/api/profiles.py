"""/api/profiles: the estimator profiles a show can run (app/profiles.py)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from app.console.api.deps import ConsoleDep, require_token
from app.console.api.models import ProfileSummary, refusals

router = APIRouter(
    prefix="/api/profiles", tags=["profiles"], dependencies=[Depends(require_token)], responses=refusals()
)


@router.get("", response_model=list[ProfileSummary])
def list_profiles(console: ConsoleDep) -> list[dict[str, Any]]:
    """The built-in profiles (configs/profiles/) and the operator's own ($VFS_DATA_DIR/profiles/),
    each with its version, a one-line description and every setting."""
    return [p.summary() | {"settings": p.config.model_dump(mode="json")} for p in console.profiles()]
