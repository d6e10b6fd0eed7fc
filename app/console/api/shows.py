"""/api/shows: create, start, stop, status, history, motion export (JSON Lines, BVH, glTF)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Response
from fastapi.responses import StreamingResponse

from app.console.api.deps import ConsoleDep, ShowId, require_token
from app.console.api.models import Show, refusals
from app.console.console import ConsoleError
from app.console.show_spec import ShowSpec
from app.show_export import records_bvh, show_glb, takes_from_records
from estimator.body import Body

#: Bytes per piece of a streamed export.
EXPORT_CHUNK_BYTES = 1 << 20
router = APIRouter(
    prefix="/api/shows", tags=["shows"], dependencies=[Depends(require_token)], responses=refusals(404, 409)
)


@router.get("", response_model=list[Show])
def list_shows(console: ConsoleDep) -> list[dict]:
    """Every show, newest first, with its configuration and statistics (the history)."""
    return console.store.shows()


@router.post("", response_model=Show, status_code=201)
def create_show(spec: ShowSpec, console: ConsoleDep) -> dict:
    """A new show (not started): body, dictionary and camera set by name, and its source."""
    return console.create_show(spec)


@router.get("/{show_id}", response_model=Show)
def get_show(show_id: ShowId, console: ConsoleDep) -> dict:
    """Stored state; while it runs also `live`: fps, latency, per-camera state."""
    return console.show(show_id)


@router.post("/{show_id}/start", response_model=Show)
def start_show(show_id: ShowId, console: ConsoleDep) -> dict:
    return console.start_show(show_id)


@router.post("/{show_id}/stop", response_model=Show)
def stop_show(show_id: ShowId, console: ConsoleDep) -> dict:
    return console.stop_show(show_id)


@router.get("/{show_id}/motion.jsonl", responses={200: {"content": {"application/x-ndjson": {}}}})
def motion_jsonl(show_id: ShowId, console: ConsoleDep) -> StreamingResponse:
    """The estimated and smoothed motion, one estimate record per line (docs/formats.md),
    streamed as stored (no parsing) in chunks of about a megabyte."""
    console.show(show_id)

    def lines() -> Iterator[bytes]:
        chunk: list[bytes] = []
        size = 0
        for text in console.store.motion_json(show_id):
            chunk.append(text)
            size += len(text) + 1
            if size >= EXPORT_CHUNK_BYTES:  # one hop between threads per chunk, not per line
                yield b"\n".join(chunk) + b"\n"
                chunk, size = [], 0
        if chunk:
            yield b"\n".join(chunk) + b"\n"

    headers = {"Content-Disposition": f'attachment; filename="show{show_id}.jsonl"'}
    return StreamingResponse(lines(), media_type="application/x-ndjson", headers=headers)


def _body_and_records(console: ConsoleDep, show_id: int) -> tuple[Body, list[dict]]:
    rec = console.show(show_id)
    return console.body(ShowSpec.model_validate(rec["config"]).body), list(console.store.motion(show_id))


@router.get("/{show_id}/motion.bvh", responses={200: {"content": {"text/plain": {}}}})
def motion_bvh(
    show_id: ShowId,
    console: ConsoleDep,
    take: Annotated[
        int | None, Query(ge=0, le=2**31 - 1, description="which take (default: the first with motion)")
    ] = None,
) -> Response:
    """One take's smoothed motion as BVH (metres, the body's rig, the estimated root position)."""
    rec = console.show(show_id)
    body = console.body(ShowSpec.model_validate(rec["config"]).body)
    takes = console.store.takes(show_id)
    data = None
    for k in takes if take is None else [take]:  # default: the first take with two smoothed frames
        try:
            data = records_bvh(body, list(console.store.motion(show_id, k)), k)  # one take's records parsed
            break
        except ValueError:
            continue
    if data is None:
        which = "no take" if take is None else f"take {take} is not one"
        raise ConsoleError(
            409, f"show {show_id}: {which} with two smoothed frames or more (takes: {takes}); nothing to export yet"
        )
    suffix = "" if take is None else f"-take{take}"
    headers = {"Content-Disposition": f'attachment; filename="show{show_id}{suffix}.bvh"'}
    return Response(data, media_type="text/plain", headers=headers)


@router.get("/{show_id}/motion.glb", responses={200: {"content": {"model/gltf-binary": {}}}})
def motion_glb(
    show_id: ShowId,
    console: ConsoleDep,
    raw: Annotated[bool, Query(description="also the raw estimate, an animation per take")] = False,
) -> Response:
    """The show as glTF 2.0 (binary): the subject's skinned body, and the smoothed motion as
    one animation per take (docs/formats.md)."""
    body, records = _body_and_records(console, show_id)
    takes = takes_from_records(records, body.skeleton.names)
    if raw:
        takes += takes_from_records(records, body.skeleton.names, "raw")
    if not takes:
        raise ConsoleError(409, f"show {show_id} has no estimated frames: nothing to export as glTF yet")
    headers = {"Content-Disposition": f'attachment; filename="show{show_id}.glb"'}
    return Response(show_glb(body, takes, f"show {show_id}"), media_type="model/gltf-binary", headers=headers)
