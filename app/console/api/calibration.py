"""/api/calibrations: upload board images (zip), calibrate as a job, look at the detections."""

from __future__ import annotations

import re
from typing import Annotated

import cv2
from fastapi import APIRouter, Depends, File, Form, Response, UploadFile
from fastapi.responses import FileResponse

from app.console.api.deps import NAME_PATTERN, ConsoleDep, require_token
from app.console.api.models import JobStatus, refusals
from app.console.console import ConsoleError

router = APIRouter(
    prefix="/api/calibrations",
    tags=["calibration"],
    dependencies=[Depends(require_token)],
    responses=refusals(404, 413),
)
NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")


@router.post("", response_model=JobStatus, status_code=202)
def start_calibration(
    camera_set: Annotated[
        str,
        Form(
            min_length=1,
            max_length=80,
            pattern=NAME_PATTERN,
            description="camera set to write (its areas are kept); with intrinsics_only the lenses' name",
        ),
    ],
    archive: Annotated[UploadFile, File(description="zip: board.json and one folder of images per camera")],
    console: ConsoleDep,
    intrinsics_only: Annotated[
        bool, Form(description="each camera's lens alone: no shared views or floor view needed, no camera set written")
    ] = False,
) -> dict:
    """Start calibrating; poll GET /api/jobs/{id}: its result holds the report (the folder,
    relative to the data folder; per camera:
    views used, rejected views with reasons, coverage, errors; the share graph). The archive
    is unpacked on a worker thread within VFS_UPLOAD_MB, VFS_UPLOAD_UNPACKED_MB and
    VFS_UPLOAD_FILES; a refused one leaves nothing behind."""
    return vars(console.calibration_job(camera_set, archive.file, intrinsics_only))


@router.get("/{job_id}/lenses.json", responses={200: {"content": {"application/json": {}}}})
def lenses_file(job_id: str, console: ConsoleDep) -> FileResponse:
    """The intrinsics file (docs/formats.md) an intrinsics-only calibration wrote, for
    `vfs calibrate --intrinsics` in a later session."""
    job = console.jobs.get(job_id)
    if job is None or job.kind != "calibration" or "lenses" not in job.result:
        raise ConsoleError(404, f"no intrinsics-only calibration {job_id!r} that has finished")
    name = job.result["lenses"]
    return FileResponse(console.lenses_path(name), media_type="application/json", filename=f"{name}.json")


@router.get("/{job_id}/detections/{camera}/{view}.jpg", responses={200: {"content": {"image/jpeg": {}}}})
def detection_image(job_id: str, camera: str, view: str, console: ConsoleDep) -> Response:
    """A board image with the corners found drawn (green), or the reason it was rejected (red)."""
    from app.calibrate import load_session
    from estimator.calibration.board import BoardDetector

    job = console.jobs.get(job_id)
    if job is None or job.kind != "calibration" or "folder" not in job.result:
        raise ConsoleError(404, f"no calibration {job_id!r}")
    session, files = load_session(console.settings.data_dir / job.result["folder"])
    path = files.get(camera, {}).get(view)
    if path is None:
        raise ConsoleError(404, f"calibration {job_id} has no image {camera}/{view}")
    grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise ConsoleError(422, f"{camera}/{view} cannot be read as an image")
    det = BoardDetector(session.board).detect(grey)
    img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    if det.ok:
        for x, y in det.corners:
            cv2.circle(img, (round(x), round(y)), 3, (0, 220, 0), -1, cv2.LINE_AA)
    else:
        cv2.putText(img, (det.reason or "")[:70], (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ConsoleError(500, "could not encode the image")
    return Response(buf.tobytes(), media_type="image/jpeg")
