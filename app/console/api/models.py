"""Pydantic models of the REST API's answers (requests reuse the show and camera-set models)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class Health(BaseModel):
    status: str = "ok"
    version: str
    show_running: int | None = Field(None, description="id of the running show, if any")
    stream_clients: int
    viewer_port: int | None = Field(None, description="port of the viser 3D view on this host")


class CameraStatus(BaseModel):
    name: str
    state: str = Field(description="waiting, searching, tracking, bumped, ended or error")
    fps: float
    captured: int
    dropped: int = Field(description="frames overwritten in the capture queue (the pipeline was behind)")
    unmatched: int = Field(description="frames without a partner of the other cameras within half a frame")
    score: float | None = None
    error: str | None = None
    late: int = Field(0, description="recorded frames skipped because reading fell behind")
    skew_ms: float | None = Field(None, description="mean |capture time - the set's median| of recent sets")
    bumped: bool = Field(False, description="static background features moved beyond the threshold")
    bump_px: float | None = Field(None, description="median motion of the static background features")


class ShowStatus(BaseModel):
    id: int
    state: str
    starting: dict[str, Any] | None = Field(
        None, description="while starting: `step` (what it does now) and `percent` (0 to 100)"
    )
    first_frame_s: float | None = Field(None, description="seconds from Start to the show's first estimated frame set")
    alarms: list[dict[str, Any]] = Field(
        default_factory=list,
        description="what is wrong now: key, level (amber, red), panel, camera, message (app/console/health.py)",
    )
    error: str | None = None
    frames: int
    fps: float
    profile: dict[str, Any] = Field(description="the estimator profile the show runs: name and version")
    plan: str = Field(
        description="where the cameras' half runs beside the fit: process, thread or inline; cluster: on the "
        "Ray cluster of `vfs serve --cluster`"
    )
    cluster: dict[str, Any] | None = Field(
        None,
        description="on a cluster: its address, the cameras whose worker is restarting, the camera failovers "
        "([frame, camera]), the frames where the fitter began again, the frame sets lost, each camera worker's "
        "process id (docs/cluster.md)",
    )
    posture_every: int = Field(description="the posture interval in force (frame sets per posture estimate)")
    posture_every_target: int = Field(description="the interval asked for; the show degrades from it when behind")
    posture_rate_changes: int = Field(0, description="how often the interval in force changed")
    late_postures: int = Field(
        0,
        description="posture fits that took effect after their own frame set: the set did not wait for them "
        "longer than the show's posture_wait_ms",
    )
    skipped: int = Field(0, description="frame sets skipped because the show fell behind the latency rule")
    outputs: list[dict[str, Any]] = Field(
        default_factory=list, description="UDP pose receivers: protocol, host, port, frames sent, send errors"
    )
    latency_ms: dict[str, float | None] = Field(description="capture to estimate, p50 and p99")
    capture_to_send_ms: dict[str, float | None] = Field(description="capture to websocket send, p50 and p99")
    posture_ms_p50: float | None = None
    stream_clients: int
    position: list[float] | None = None
    area: str | None = None
    cameras: list[CameraStatus]


class Show(BaseModel):
    id: int
    name: str
    created_at: float
    started_at: float | None = None
    stopped_at: float | None = None
    state: str = Field(description="created, running, stopped, failed or interrupted (the server died)")
    config: dict[str, Any]
    stats: dict[str, Any]
    error: str | None = None
    frames: int = Field(description="estimated frames stored")
    live: ShowStatus | None = None


class Asset(BaseModel):
    name: str
    path: str
    created_at: float
    meta: dict[str, Any]


class JobStatus(BaseModel):
    id: str
    kind: str
    state: str
    progress: float
    message: str
    result: dict[str, Any]


class ProfileSummary(BaseModel):
    name: str
    version: int
    description: str = Field(description="one line: what the profile is for")
    settings: dict[str, Any] = Field(description="every estimator setting of the profile (estimator/config.py)")


class ErrorAnswer(BaseModel):
    """A refused request: what was wrong and how to fix it, in one sentence, and the request
    field it is about where there is one."""

    detail: str
    field: str | None = Field(None, description="the field's path, e.g. `source` or `camera_set`; null if none")


class FieldProblem(BaseModel):
    field: str = Field(description="the field's path, e.g. `config.search.n_candidates` or `outputs.0.port`")
    message: str


class ValidationAnswer(BaseModel):
    """A request that failed validation: `detail` names the first bad field; `field` and
    `errors` are given where the request's own fields were at fault (not for a 422 about
    the state of things, such as footage that does not exist)."""

    detail: str
    field: str | None = None
    errors: list[FieldProblem] = Field(default_factory=list)


def refusals(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for the error answers a route may give (beside 400, 401, 403, 421
    and 422, which every API route may)."""
    words = {
        400: "the body could not be parsed (not JSON, or a broken form)",
        401: "the console's token is missing or wrong",
        403: "sent by another site's page (Origin), refused",
        404: "no such show, camera set, asset or job",
        409: "not now: the state of a show or an asset does not allow it",
        413: "over an upload limit",
        421: "the Host names no name of this console (VFS_ALLOWED_HOSTS)",
        422: "invalid request, or a request the stored state cannot serve",
        503: "this machine cannot do it now (a model file or a device it needs is missing)",
    }
    out: dict[int | str, dict[str, Any]] = {}
    for s in sorted({400, 401, 403, 421, 422, *statuses}):
        out[s] = {"model": ValidationAnswer if s == 422 else ErrorAnswer, "description": words[s]}
    return out
