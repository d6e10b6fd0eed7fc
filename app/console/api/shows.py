"""/api/shows: create, start, stop, status, history, motion export."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from fastapi import APIRouter, Depends, Response
from fastapi.responses import StreamingResponse

from app.console.api.deps import ConsoleDep, require_token
from app.console.api.models import Show
from app.console.console import ConsoleError
from app.console.show import ShowSpec

router = APIRouter(prefix="/api/shows", tags=["shows"], dependencies=[Depends(require_token)])


@router.get("", response_model=list[Show])
def list_shows(console: ConsoleDep) -> list[dict]:
    """Every show, newest first, with its configuration and statistics (the history)."""
    return console.store.shows()


@router.post("", response_model=Show, status_code=201)
def create_show(spec: ShowSpec, console: ConsoleDep) -> dict:
    """A new show (not started): body, dictionary and camera set by name, and its source."""
    return console.create_show(spec)


@router.get("/{show_id}", response_model=Show)
def get_show(show_id: int, console: ConsoleDep) -> dict:
    """Stored state; while it runs also `live`: fps, latency, per-camera state."""
    return console.show(show_id)


@router.post("/{show_id}/start", response_model=Show)
def start_show(show_id: int, console: ConsoleDep) -> dict:
    return console.start_show(show_id)


@router.post("/{show_id}/stop", response_model=Show)
def stop_show(show_id: int, console: ConsoleDep) -> dict:
    return console.stop_show(show_id)


@router.get("/{show_id}/motion.jsonl")
def motion_jsonl(show_id: int, console: ConsoleDep) -> StreamingResponse:
    """The estimated and smoothed motion, one estimate record per line (docs/formats.md)."""
    console.show(show_id)

    def lines() -> Iterator[bytes]:
        for rec in console.store.motion(show_id):
            yield (json.dumps(rec) + "\n").encode()

    headers = {"Content-Disposition": f'attachment; filename="show{show_id}.jsonl"'}
    return StreamingResponse(lines(), media_type="application/x-ndjson", headers=headers)


@router.get("/{show_id}/motion.bvh")
def motion_bvh(show_id: int, console: ConsoleDep) -> Response:
    """The smoothed motion as BVH (metres, the body's rig, the estimated root position)."""
    from estimator.bvh import motion_from_rotations, write_bvh
    from estimator.skeleton import matrix_from_quat_wxyz

    rec = console.show(show_id)
    body = console.body(ShowSpec.model_validate(rec["config"]).body)
    names = body.skeleton.names
    rows = [r for r in console.store.motion(show_id) if r["smoothed"]["rotations"] and r["smoothed"]["position"]]
    if len(rows) < 2:
        raise ConsoleError(409, f"show {show_id} has {len(rows)} estimated frames: nothing to export as BVH yet")
    q = np.array([[r["smoothed"]["rotations"][n] for n in names] for r in rows])
    root = np.array([r["smoothed"]["position"] for r in rows])
    frame_time = float(np.median(np.diff([r["t"] for r in rows])))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "motion.bvh"
        write_bvh(motion_from_rotations(body.skeleton, matrix_from_quat_wxyz(q), root, frame_time), path)
        data = path.read_bytes()
    headers = {"Content-Disposition": f'attachment; filename="show{show_id}.bvh"'}
    return Response(data, media_type="text/plain", headers=headers)
