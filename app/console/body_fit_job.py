"""The console's body-fit job (POST /api/bodies/fit): `vfs body fit` on footage of the
stage (a walk-in, or the first seconds of a show), run on a thread; the fitted body is
registered under a new name with its fit in the asset's meta (app/body_fit.py)."""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Iterator, Sequence
from typing import Any

from app.body_fit import fit_body
from app.cache import anny_model_path
from app.console.console import Console, ConsoleError, Job
from app.console.show import open_sources
from app.console.show_spec import RecordedSourceSpec
from app.console.sources import FrameSource, SourceError
from app.profiles import ProfileError, load_profile
from estimator.body import PhenotypeModel
from estimator.body_fit import SLIDERS
from estimator.frames import FrameSet

log = logging.getLogger(__name__)


def _frame_sets(sources: dict[str, FrameSource], fps: float) -> Iterator[FrameSet]:
    """The sources' frame sets from their start, until one of them ends."""
    for s in sources.values():
        s.rewind()
    f = 0
    while True:
        imgs = {}
        for name, s in sources.items():
            img = s.read()
            if img is None:
                return
            imgs[name] = img
        yield FrameSet(f, f / fps, imgs)
        f += 1


def start_body_fit(
    console: Console,
    name: str,
    start_body: str,
    dictionary: str,
    camera_set: str,
    source: RecordedSourceSpec,
    profile: str = "best",
    seconds: float = 3.0,
    rounds: int = 2,
    sliders: Sequence[str] = SLIDERS,
) -> Job:
    """Check everything a fit needs now (a 4xx naming the field), then fit on a thread:
    the job's progress runs to 1 and its result is the fit's summary and the new body's name."""
    if console.store.asset("body", name) is not None:
        raise ConsoleError(409, f"a body named {name!r} exists; choose another name", field="name")
    unknown = [s for s in sliders if s not in SLIDERS]
    if unknown or not sliders:
        raise ConsoleError(422, f"sliders {list(sliders)}: choose one or more of {', '.join(SLIDERS)}", "sliders")
    body = console.body(start_body)
    d = console.dictionary(dictionary)
    if tuple(d.joint_names) != tuple(body.skeleton.names):
        raise ConsoleError(
            422, f"dictionary {dictionary!r} was built for another rig than body {start_body!r}", "dictionary"
        )
    cams = console.camera_set(camera_set)
    try:
        config = load_profile(profile, console.profiles_dir).config
    except ProfileError as exc:
        raise ConsoleError(422, f"profile: {exc}", field="profile") from None
    console.check_source_allowed(source)
    try:  # streamed from disk: the fit reads its first seconds, once a round
        sources, backgrounds = open_sources(source.model_copy(update={"preload": False}), cams)
    except SourceError as exc:
        raise ConsoleError(422, f"source: {exc}", field="source") from None
    job = Job(id=uuid.uuid4().hex[:12], kind="body-fit")
    console.jobs[job.id] = job
    out = console.settings.data_dir / "bodies" / f"{name}.npz"
    fps = cams.cameras[0].fps

    def progress(x: float) -> None:
        job.progress = min(0.99, x)

    def run() -> None:
        try:
            fitted = fit_body(
                PhenotypeModel(anny_model_path(console.settings.cache_dir)),
                body,
                d,
                cams,
                config,
                backgrounds,
                lambda: _frame_sets(sources, fps),
                seconds,
                rounds,
                sliders,
                progress,
            )
            out.parent.mkdir(parents=True, exist_ok=True)
            fitted.body.save(out)
            summary: dict[str, Any] = fitted.summary() | {"start_body": start_body, "footage_s": seconds}
            console.store.put_asset("body", name, out, summary)
            job.result, job.progress, job.state = {"name": name, **summary}, 1.0, "done"
        except ValueError as exc:  # nobody on the stage, and the like: said in words
            job.state, job.message = "failed", str(exc)
        except Exception as exc:
            log.exception("body-fit job %s failed", job.id)
            job.state, job.message = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            for s in sources.values():
                s.close()

    threading.Thread(target=run, name=f"job-{job.id}", daemon=True).start()
    return job
