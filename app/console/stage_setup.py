"""Your own stage, step by step (the console's /setup page): footage uploaded into the data
folder, the empty stage captured from live cameras (or the one a recording brings shown),
and a body made from phenotype sliders with a preview. Each step is checked when it is
taken, so that the show made at the end starts."""

from __future__ import annotations

import base64
import re
import shutil
import time
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np

from app.cache import cached_body
from app.console.console import Console, ConsoleError
from app.console.show import BACKGROUND_FRAMES, open_sources, probe_sources
from app.console.show_spec import LiveSourceSpec, RecordedSourceSpec
from app.console.sources import SourceError
from app.video import VIDEO_SUFFIXES, open_writer
from estimator.body import Body, Phenotype

#: An uploaded file's name: the camera's footage (`cam0.mkv`) or its empty stage (`background_cam0.mkv`).
FOOTAGE_NAME = re.compile(r"^(background_)?([A-Za-z0-9_.-]{1,64})(\.[A-Za-z0-9]{2,5})$")
#: Preview image: pixels per metre and the margin around the body.
PREVIEW_PX_PER_M, PREVIEW_MARGIN_PX = 180, 12


def jpeg_b64(image: np.ndarray, width: int = 240) -> str:
    """A small JPEG of a grey image, base64, for a page to show."""
    small = cv2.resize(image, (width, max(1, round(width * image.shape[0] / image.shape[1]))))
    ok, data = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 75])
    if not ok:
        raise ConsoleError(500, "the snapshot could not be encoded as JPEG")
    return base64.b64encode(data.tobytes()).decode()


def save_footage(
    console: Console, name: str, camera_set: str, files: list[tuple[str, BinaryIO, int]]
) -> dict[str, Any]:
    """Uploaded footage (file name, data, size) saved as <data_dir>/footage/<name>/, one
    video per camera of the set and optionally its empty stage; then every camera tried
    (probe_sources). Returns the recorded source to show and the cameras' checks. A 4xx
    names the file or the camera, and nothing stays on disk."""
    cams = console.camera_set(camera_set)
    limits = console.settings.upload_limits
    if len(files) > limits.max_files:
        raise ConsoleError(413, f"{len(files)} files; at most {limits.max_files} are accepted (VFS_UPLOAD_FILES)")
    if sum(size for _, _, size in files) > limits.max_bytes:
        raise ConsoleError(413, f"the files are larger than {limits.max_bytes // 2**20} MB in all (VFS_UPLOAD_MB)")
    footage: dict[str, str] = {}
    backgrounds: dict[str, str] = {}
    for fname, _, _ in files:
        m = FOOTAGE_NAME.match(Path(fname).name)
        if m is None or m.group(3).lower() not in VIDEO_SUFFIXES:
            raise ConsoleError(
                422,
                f"{fname!r}: name each video after its camera ({', '.join(c + '.mkv' for c in cams.names)}) and an "
                f"empty-stage clip background_<camera>.mkv; videos are {', '.join(VIDEO_SUFFIXES)}",
                field="files",
            )
        camera = m.group(2)
        if camera not in cams.names:
            raise ConsoleError(
                422,
                f"{fname}: camera {camera!r} is not in camera set {camera_set!r} ({', '.join(cams.names)})",
                "files",
            )
        (backgrounds if m.group(1) else footage)[camera] = Path(fname).name
    missing = [c for c in cams.names if c not in footage]
    if missing:
        raise ConsoleError(422, f"no footage for cameras {missing}: upload one video per camera", field="files")
    folder = console.settings.data_dir / "footage" / name
    if folder.exists():
        raise ConsoleError(409, f"footage {name!r} exists; choose another name", field="name")
    folder.mkdir(parents=True)
    try:
        for fname, data, _ in files:
            with (folder / Path(fname).name).open("wb") as out:
                shutil.copyfileobj(data, out)
        source = RecordedSourceSpec(
            kind="recorded",
            paths={c: str(folder / f) for c, f in footage.items()},
            backgrounds={c: str(folder / f) for c, f in backgrounds.items()},
        )
        checked = probe_sources(source, cams)
        bad = {c: r["error"] for c, r in checked.items() if not r["ok"]}
        if bad:
            raise ConsoleError(422, "; ".join(f"camera {c}: {e}" for c, e in bad.items()), field="files")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return {"source": source.model_dump(mode="json"), "cameras": checked}


def stage_backgrounds(console: Console, camera_set: str, source: RecordedSourceSpec | LiveSourceSpec) -> dict[str, Any]:
    """The empty stage a show of `source` would subtract. Live cameras: captured now
    (BACKGROUND_FRAMES frames each, kept as clips in <data_dir>/backgrounds/<time>/) and
    put into the source returned; recorded footage: the clip beside it, or its first
    frames. Per camera a snapshot of the median image."""
    cams = console.camera_set(camera_set)
    console.check_source_allowed(source)
    try:
        if console.settings.cluster is not None and isinstance(source, LiveSourceSpec):
            # On a cluster each live camera is opened on the machine it is wired to.
            from app.cluster.live import empty_stage_where_wired

            frames = empty_stage_where_wired(console.settings.cluster, source, cams)
        else:
            sources, frames = open_sources(source, cams)
            for s in sources.values():
                s.close()
    except SourceError as exc:
        raise ConsoleError(422, f"source: {exc}", field="source") from None
    spec = source
    if isinstance(source, LiveSourceSpec):
        folder = console.settings.data_dir / "backgrounds" / time.strftime("%Y%m%d-%H%M%S")
        folder.mkdir(parents=True, exist_ok=True)
        kept = {}
        for name, imgs in frames.items():
            path = folder / f"background_{name}.mkv"
            writer = open_writer(path, cams.camera(name).fps, (imgs[0].shape[1], imgs[0].shape[0]))
            for img in imgs[:BACKGROUND_FRAMES]:
                writer.write(img)
            writer.release()
            kept[name] = str(path)
        spec = source.model_copy(update={"backgrounds": kept})
    snapshots = {n: jpeg_b64(np.median(np.stack(imgs), axis=0).astype(np.uint8)) for n, imgs in frames.items()}
    return {"source": spec.model_dump(mode="json"), "snapshots": snapshots}


def body_preview_png(body: Body) -> bytes:
    """The body at rest from the front and from its left side (orthographic silhouettes
    of its mesh, the floor at the bottom), with its height, as PNG."""
    v, f = body.full.vertices, body.full.faces
    height_m = float(v[:, 1].max() - v[:, 1].min())
    views = []
    for axis in (0, 2):  # front: x across; side: z across
        u, w = v[:, axis], v[:, 1]
        size = (
            int((w.max() - w.min()) * PREVIEW_PX_PER_M) + 2 * PREVIEW_MARGIN_PX,
            int((u.max() - u.min()) * PREVIEW_PX_PER_M) + 2 * PREVIEW_MARGIN_PX,
        )
        img = np.full(size, 24, np.uint8)
        px = np.stack(
            [
                (u - u.min()) * PREVIEW_PX_PER_M + PREVIEW_MARGIN_PX,
                (w.max() - w) * PREVIEW_PX_PER_M + PREVIEW_MARGIN_PX,
            ],
            axis=1,
        )
        for tri in np.round(px[f]).astype(np.int32):  # one at a time: fillPoly's even-odd rule cuts shared edges
            cv2.fillConvexPoly(img, tri, 215)
        views.append(img)
    rows = max(im.shape[0] for im in views)
    canvas = np.hstack([np.pad(im, ((rows - im.shape[0], 0), (0, 0)), constant_values=24) for im in views])
    cv2.putText(canvas, f"{height_m:.2f} m", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, 255, 1, cv2.LINE_AA)
    ok, data = cv2.imencode(".png", canvas)
    if not ok:
        raise ConsoleError(500, "the preview could not be encoded as PNG")
    return data.tobytes()


def phenotype_body(console: Console, phenotype: Phenotype, match_faces: int = 2000) -> tuple[Body, Path]:
    """The body of `phenotype`, built once and then read from the console's cache."""
    try:
        return cached_body(console.settings.cache_dir, phenotype, match_faces)
    except ValueError as exc:  # sliders at extremes the body model cannot make a plausible body of
        raise ConsoleError(
            422, f"these sliders give no plausible body ({exc}); move them nearer 0.5", "phenotype"
        ) from None
    except (OSError, RuntimeError) as exc:
        raise ConsoleError(503, f"the body cannot be built here: {exc}") from None


def register_body(console: Console, name: str, phenotype: Phenotype, match_faces: int = 2000) -> dict[str, Any]:
    """The body of `phenotype` registered as `name` (409 when that name is taken)."""
    if console.store.asset("body", name) is not None:
        raise ConsoleError(409, f"a body named {name!r} exists; choose another name", field="name")
    _, path = phenotype_body(console, phenotype, match_faces)
    meta = {"phenotype": {k: float(getattr(phenotype, k)) for k in vars(phenotype)}}
    console.store.put_asset("body", name, path, meta)
    return console.store.asset("body", name) or {"name": name, "path": str(path), "meta": meta}
