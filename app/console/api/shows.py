"""/api/shows: create, start, stop, status, history, motion export (JSON Lines, BVH, glTF)."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query, Response
from fastapi.responses import FileResponse, StreamingResponse
from starlette.background import BackgroundTask

from app.console.api.deps import ConsoleDep, ShowId, require_token
from app.console.api.models import Show, refusals
from app.console.console import ConsoleError
from app.console.show_spec import ShowSpec
from app.show_export import show_glb, takes_from_records, write_records_bvh

#: Bytes per piece of a streamed export.
EXPORT_CHUNK_BYTES = 1 << 20
#: Metres per BVH length unit.
UNIT_M = {"m": 1.0, "cm": 0.01}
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


TakeQuery = Annotated[int | None, Query(ge=0, le=2**31 - 1, description="only this take (GET .../takes lists them)")]
StartS = Annotated[
    float | None, Query(ge=0, le=1e7, allow_inf_nan=False, description="from this second of the take (its `t`)")
]
EndS = Annotated[float | None, Query(ge=0, le=1e7, allow_inf_nan=False, description="to this second of the take")]


def export_name(show_id: int, take: int | None, start_s: float | None, end_s: float | None, suffix: str) -> str:
    """The download's file name: the show, the take and the time range it holds."""
    name = f"show{show_id}" + ("" if take is None else f"-take{take}")
    if start_s is not None or end_s is not None:
        name += f"-{start_s or 0:g}-{'end' if end_s is None else f'{end_s:g}'}s"
    return f"{name}.{suffix}"


def check_range(start_s: float | None, end_s: float | None) -> None:
    if start_s is not None and end_s is not None and end_s < start_s:
        raise ConsoleError(422, f"end_s {end_s:g} lies before start_s {start_s:g}: give the range in order", "end_s")


@router.get("/{show_id}/health")
def show_health(show_id: ShowId, console: ConsoleDep) -> dict:
    """The show's health over the last minutes (one sample a second: the pipeline's rate,
    capture -> send, per camera its rate, drops and late frames a second, the score), its
    alarms now and the log of alarms raised and cleared; a show that is not the one on the
    stage has its stored log only."""
    rec = console.show(show_id)
    runner = console.runner
    if runner is not None and runner.show_id == show_id:
        h = runner.health
        return {"history": list(h.history), "alarms": [a.to_dict() for a in h.alarms], "log": list(h.log)}
    return {"history": [], "alarms": [], "log": (rec.get("stats") or {}).get("alarms", [])}


@router.get("/{show_id}/takes")
def show_takes(show_id: ShowId, console: ConsoleDep) -> list[dict]:
    """The takes of the show's stored motion: per take its records and first and last second."""
    console.show(show_id)
    return console.store.take_spans(show_id)


@router.get("/{show_id}/motion.jsonl", responses={200: {"content": {"application/x-ndjson": {}}}})
def motion_jsonl(
    show_id: ShowId, console: ConsoleDep, take: TakeQuery = None, start_s: StartS = None, end_s: EndS = None
) -> StreamingResponse:
    """The estimated and smoothed motion, one estimate record per line (docs/formats.md), of
    one take and a time range if asked, streamed as stored (no parsing) in chunks of about a
    megabyte."""
    console.show(show_id)
    check_range(start_s, end_s)

    def lines() -> Iterator[bytes]:
        chunk: list[bytes] = []
        size = 0
        for text in console.store.motion_json(show_id, take, start_s, end_s):
            chunk.append(text)
            size += len(text) + 1
            if size >= EXPORT_CHUNK_BYTES:  # one hop between threads per chunk, not per line
                yield b"\n".join(chunk) + b"\n"
                chunk, size = [], 0
        if chunk:
            yield b"\n".join(chunk) + b"\n"

    headers = {"Content-Disposition": f'attachment; filename="{export_name(show_id, take, start_s, end_s, "jsonl")}"'}
    return StreamingResponse(lines(), media_type="application/x-ndjson", headers=headers)


@router.get("/{show_id}/motion.bvh", responses={200: {"content": {"text/plain": {}}}})
def motion_bvh(
    show_id: ShowId,
    console: ConsoleDep,
    take: TakeQuery = None,
    start_s: StartS = None,
    end_s: EndS = None,
    fps: Annotated[
        float | None,
        Query(gt=0, le=1000, allow_inf_nan=False, description="frames per second (default: the show's camera rate)"),
    ] = None,
    unit: Annotated[Literal["m", "cm"], Query(description="the file's length unit")] = "m",
) -> Response:
    """One take's smoothed motion as BVH (the body's rig, the estimated root position),
    resampled to a fixed rate from the first frame in the range; by default the first take
    with two smoothed frames or more, whole."""
    rec = console.show(show_id)
    check_range(start_s, end_s)
    spec = ShowSpec.model_validate(rec["config"])
    body = console.body(spec.body)
    if fps is None:
        try:
            fps = console.camera_set(spec.camera_set).cameras[0].fps
        except ConsoleError:  # the camera set was removed since: say so instead of guessing a rate
            raise ConsoleError(
                409, f"show {show_id}'s camera set {spec.camera_set!r} is gone: give fps", field="fps"
            ) from None
    takes = console.store.takes(show_id)
    tmp = Path(tempfile.mkdtemp(prefix="vfs-bvh-"))
    out = tmp / "motion.bvh"
    written = False
    for k in takes if take is None else [take]:  # default: the first take with two smoothed frames
        try:
            records = list(console.store.motion(show_id, k, start_s, end_s))  # one take's records parsed
            write_records_bvh(body, records, out, k, fps, UNIT_M[unit])
            written = True
            break
        except ValueError:
            continue
    if not written:
        shutil.rmtree(tmp, ignore_errors=True)
        which = "no take" if take is None else f"take {take} is not one"
        span = "" if start_s is None and end_s is None else " in that time range"
        raise ConsoleError(
            409,
            f"show {show_id}: {which} with two smoothed frames or more{span} (takes: {takes}); nothing to export yet",
        )
    # Streamed from the file, which goes once it is sent: a long take's BVH is never held whole.
    return FileResponse(
        out,
        media_type="text/plain",
        filename=export_name(show_id, take, start_s, end_s, "bvh"),
        background=BackgroundTask(shutil.rmtree, tmp, ignore_errors=True),
    )


@router.get("/{show_id}/motion.glb", responses={200: {"content": {"model/gltf-binary": {}}}})
def motion_glb(
    show_id: ShowId,
    console: ConsoleDep,
    take: TakeQuery = None,
    start_s: StartS = None,
    end_s: EndS = None,
    raw: Annotated[bool, Query(description="also the raw estimate, an animation per take")] = False,
) -> Response:
    """The show as glTF 2.0 (binary): the subject's skinned body, and the smoothed motion as
    one animation per take (docs/formats.md); of one take and a time range if asked."""
    rec = console.show(show_id)
    check_range(start_s, end_s)
    body = console.body(ShowSpec.model_validate(rec["config"]).body)
    records = list(console.store.motion(show_id, take, start_s, end_s))
    takes = takes_from_records(records, body.skeleton.names)
    if raw:
        takes += takes_from_records(records, body.skeleton.names, "raw")
    if not takes:
        raise ConsoleError(409, f"show {show_id} has no estimated frames there: nothing to export as glTF yet")
    headers = {"Content-Disposition": f'attachment; filename="{export_name(show_id, take, start_s, end_s, "glb")}"'}
    return Response(show_glb(body, takes, f"show {show_id}"), media_type="model/gltf-binary", headers=headers)
