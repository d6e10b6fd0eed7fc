"""The console's state, independent of HTTP: the database, the assets, the one show that runs
on the stage at a time, the pose stream hub, the 3D view and background jobs.

The REST routers (app/console/api/) are thin: they validate, call a method here and translate
`ConsoleError` into a 4xx answer.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from app.console.outputs import OutputTarget
from app.console.pose_hub import LatestHub
from app.console.settings import Settings
from app.console.show import ShowFrame, ShowRunner, probe_sources
from app.console.show_spec import LiveSourceSpec, RecordedSourceSpec, ShowSpec
from app.console.source_policy import SourcePolicyError, check_source
from app.console.sources import SourceError
from app.console.store import Store
from app.profiles import CUSTOM, Profile, ProfileError, list_profiles, load_profile
from estimator.body import Body
from estimator.camera import CameraSet, CameraSetError
from estimator.dictionary import PostureDictionary

log = logging.getLogger(__name__)

#: Shows that may be started: a new one, or one that ended (run again, with the same settings).
RUNNABLE_STATES = ("created", "stopped", "failed", "interrupted")


class ConsoleError(Exception):
    """A request the console cannot carry out. status: the HTTP status to answer with;
    message: one sentence, what is wrong and how to fix it; field: the request field it is
    about, where there is one (`source`, `camera_set`, ...)."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.field = field


@dataclass
class Job:
    """A background job (dictionary build) with progress in [0, 1]."""

    id: str
    kind: str
    state: str = "running"  # running, done, failed
    progress: float = 0.0
    message: str = ""
    result: dict[str, Any] = field(default_factory=dict)
    started_at: float = field(default_factory=time.time)


class Console:
    """Owns the store, the assets cache, the running show and the stream hub."""

    def __init__(
        self, settings: Settings, viewer_port: int | None = None, outputs: list[OutputTarget] | None = None
    ) -> None:
        self.settings = settings
        #: Pose receivers every show sends to (`vfs serve --vmc/--livelink`), besides its own.
        self.outputs = list(outputs or [])
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.store = Store(settings.db_path)
        self.hub = LatestHub()
        self.runner: ShowRunner | None = None
        self.jobs: dict[str, Job] = {}
        self._lock = threading.RLock()
        self._opening: int | None = None  # a show whose sources are being opened (outside the lock)
        self._loaded: dict[tuple[str, str, str], Any] = {}
        self.viewer: Any = None
        if viewer_port is not None:
            from app.console.viewer import StageView

            self.viewer = StageView("127.0.0.1", viewer_port)  # reached through the console (/viewer/, token)

    def close(self) -> None:
        if self.runner is not None:
            self.runner.stop()
        if self.viewer is not None:
            self.viewer.stop()
        self.store.close()

    # ----------------------------------------------------------------- assets

    def _asset(self, kind: str, name: str, load: Callable[[str], Any]) -> Any:
        """A registered file, read once and kept (the loaded objects are immutable)."""
        rec = self.store.asset(kind, name)
        if rec is None:
            known = [a["name"] for a in self.store.assets(kind)]
            raise ConsoleError(404, f"no {kind} named {name!r}; known: {known}", field=kind)
        key = (kind, name, rec["path"])
        if key not in self._loaded:
            try:
                self._loaded[key] = load(rec["path"])
            except (ValueError, OSError) as exc:  # the server's paths stay in its log, not in the answer
                log.warning("%s %r (%s) cannot be read: %s", kind, name, rec["path"], exc)
                why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
                raise ConsoleError(
                    422, f"{kind} {name!r} cannot be read ({why}; the console's log names the file): register it again"
                ) from None
        return self._loaded[key]

    def asset_path(self, kind: str, name: str) -> Path:
        rec = self.store.asset(kind, name)
        if rec is None:
            raise ConsoleError(404, f"no {kind} named {name!r}")
        return Path(rec["path"])

    def body(self, name: str) -> Body:
        body: Body = self._asset("body", name, Body.load)
        return body

    def dictionary(self, name: str) -> PostureDictionary:
        d: PostureDictionary = self._asset("dictionary", name, PostureDictionary.load)
        return d

    def camera_set(self, name: str) -> CameraSet:
        data = self.store.camera_set(name)
        if data is None:
            raise ConsoleError(
                404, f"no camera set named {name!r}; known: {self.store.camera_sets()}", field="camera_set"
            )
        return CameraSet.from_dict(data, where=f"camera set {name!r}")

    def put_camera_set(self, name: str, data: dict[str, Any]) -> CameraSet:
        """Validate (schema, areas naming known cameras, at least two cameras per area) and save."""
        try:
            cams = CameraSet.from_dict(data, where=f"camera set {name!r}")
        except CameraSetError as exc:
            raise ConsoleError(422, str(exc)) from None
        runner = self.runner
        if runner is not None and runner.running and runner.spec.camera_set == name:
            raise ConsoleError(
                409, f"camera set {name!r} is in use by the running show {runner.show_id}; stop it first"
            )
        self.store.put_camera_set(name, cams.to_dict())
        return cams

    def area_problems(
        self, name: str, data: dict[str, Any], stage: tuple[tuple[float, float], tuple[float, float]] | None
    ) -> list[str]:
        """Schema errors (422 at once), else what estimator.areas finds wrong with the areas."""
        from estimator.areas import area_problems

        try:
            cams = CameraSet.from_dict(data, where=f"camera set {name!r}")
        except CameraSetError as exc:
            raise ConsoleError(422, str(exc)) from None
        return area_problems(cams, stage)

    # ----------------------------------------------------------------- shows

    # ----------------------------------------------------------------- profiles

    @property
    def profiles_dir(self) -> Path:
        """The operator's own profiles (beside the built-in ones of configs/profiles/)."""
        return self.settings.data_dir / "profiles"

    def profiles(self) -> list[Profile]:
        try:
            return list_profiles(self.profiles_dir)
        except ProfileError as exc:
            raise ConsoleError(422, f"a profile file is invalid: {exc}") from None

    def resolve_profile(self, spec: ShowSpec) -> ShowSpec:
        """`spec` with the settings of its profile filled in (and the profile's version), or
        with its config body as given (profile name kept, no version): what is stored with
        the show, so that it runs with the settings it was created with."""
        if spec.config is not None:
            if "profile" in spec.model_fields_set:
                raise ConsoleError(
                    422, "profile and config: give a profile's name or a config body, not both", field="profile"
                )
            return spec.model_copy(update={"profile": CUSTOM, "profile_version": None})
        try:
            profile = load_profile(spec.profile, self.profiles_dir)
        except ProfileError as exc:
            raise ConsoleError(422, f"profile: {exc}", field="profile") from None
        return spec.model_copy(update={"config": profile.config, "profile_version": profile.version})

    def create_show(self, spec: ShowSpec) -> dict[str, Any]:
        spec = self.resolve_profile(spec)
        body = self.body(spec.body)
        d = self.dictionary(spec.dictionary)
        if tuple(d.joint_names) != tuple(body.skeleton.names):
            raise ConsoleError(
                422,
                f"dictionary {spec.dictionary!r} was built for another rig than body {spec.body!r}; rebuild it",
                field="dictionary",
            )
        cams = self.camera_set(spec.camera_set)
        names = set(spec.source.paths if spec.source.kind == "recorded" else spec.source.devices)
        if names != set(cams.names):
            raise ConsoleError(
                422,
                f"source names cameras {sorted(names)} but camera set {spec.camera_set!r} has {sorted(cams.names)}",
                field="source",
            )
        self.check_source(spec)
        if spec.source.kind == "recorded":
            missing = [f"{c}: {p}" for c, p in spec.source.paths.items() if not Path(p).exists()]
            if missing:
                raise ConsoleError(422, f"footage not found: {', '.join(missing)}", field="source.paths")
        bad = {n: r["error"] for n, r in self._probe(spec.source, cams).items() if not r["ok"]}
        if bad:  # checked now, not when the show starts
            where = "source.paths" if spec.source.kind == "recorded" else "source.devices"
            raise ConsoleError(422, "; ".join(f"camera {n}: {e}" for n, e in bad.items()), field=where)
        return self.show(self.store.create_show(spec.name, spec.model_dump(mode="json")))

    def probe_sources(self, source: RecordedSourceSpec | LiveSourceSpec, camera_set: str) -> dict[str, Any]:
        """Each camera's source tried now (app/console/show.py `probe_sources`), within the
        operator's source policy."""
        cams = self.camera_set(camera_set)
        self.check_source_allowed(source)
        return self._probe(source, cams)

    def _probe(self, source: RecordedSourceSpec | LiveSourceSpec, cams: CameraSet) -> dict[str, Any]:
        """`probe_sources` here, or for live cameras on a cluster, on the machines they are
        wired to (where their workers will open them)."""
        if self.settings.cluster is None or not isinstance(source, LiveSourceSpec):
            return probe_sources(source, cams)
        from app.cluster.live import probe_where_wired

        try:
            return probe_where_wired(self.settings.cluster, source, cams)
        except ValueError as exc:
            raise ConsoleError(422, str(exc), field="source.devices") from None

    def check_source(self, spec: ShowSpec) -> None:
        """422 unless the operator allows the show's footage or cameras (app/console/source_policy.py)."""
        self.check_source_allowed(spec.source)

    def check_source_allowed(self, source: RecordedSourceSpec | LiveSourceSpec) -> None:
        """422 unless the operator allows this footage or these cameras."""
        try:
            check_source(source, self.settings.source_root_paths, self.settings.live_source_list)
        except SourcePolicyError as exc:
            raise ConsoleError(422, f"source: {exc}", field="source") from None

    def show(self, show_id: int) -> dict[str, Any]:
        rec = self.store.show(show_id)
        if rec is None:
            raise ConsoleError(404, f"no show {show_id}")
        runner = self.runner
        if runner is not None and runner.show_id == show_id:
            rec["live"] = runner.status()
            rec["state"] = runner.state if runner.running else rec["state"]
        return rec

    def start_show(self, show_id: int) -> dict[str, Any]:
        """Open the show's sources and start it, or run a show that ended again with the same
        settings: its motion then goes on with the next take (Store.next_run). The sources
        are opened outside the console's lock (a live camera may take seconds to answer),
        with the show marked as starting."""
        with self._lock:
            rec = self.show(show_id)
            if self.runner is not None and self.runner.running:
                raise ConsoleError(409, f"show {self.runner.show_id} is running; stop it before starting another")
            if self._opening is not None:
                raise ConsoleError(409, f"show {self._opening} is opening its sources; wait, then stop it first")
            if rec["state"] not in RUNNABLE_STATES:
                raise ConsoleError(409, f"show {show_id} is {rec['state']}; stop it before running it again")
            spec = ShowSpec.model_validate(rec["config"])
            if spec.config is None:  # stored by an earlier version, or straight into the database
                spec = self.resolve_profile(spec)
            self.check_source(spec)
            body = self.body(spec.body)
            cams = self.camera_set(spec.camera_set)
            dictionary = self.dictionary(spec.dictionary)
            self._opening = show_id
            first_record, first_take = self.store.next_run(show_id)
            runs = int((rec.get("stats") or {}).get("runs", 1 if rec["state"] != "created" else 0))
        try:
            runner = ShowRunner(
                show_id,
                spec,
                body,
                dictionary,
                cams,
                self.store,
                self.hub,
                self._on_frame,
                dictionary_path=self.asset_path("dictionary", spec.dictionary),
                extra_outputs=self.outputs,
                decoded_cache=self.settings.cache_dir / "decoded",
                first_record=first_record,
                first_take=first_take,
                run=runs,
                cluster=self.settings.cluster,
            )
        except SourceError as exc:
            self.store.update_show(show_id, state="failed", error=str(exc))
            raise ConsoleError(422, f"show {show_id} cannot start: {exc}") from None
        finally:
            with self._lock:
                self._opening = None
        with self._lock:
            if self.viewer is not None:
                self.viewer.set_stage(cams)
                self.viewer.set_body(body)
            self.runner = runner
            runner.start()
            return self.show(show_id)

    def stop_show(self, show_id: int) -> dict[str, Any]:
        runner = self.runner
        if runner is None or runner.show_id != show_id or not runner.running:
            rec = self.show(show_id)
            raise ConsoleError(409, f"show {show_id} is not running (state {rec['state']})")
        runner.stop()
        return self.show(show_id)

    def recover_camera(self, name: str) -> dict[str, Any]:
        import cv2
        import numpy as np

        runner = self.runner
        if runner is None or name not in runner.cameras.names:
            raise ConsoleError(404, f"no camera {name!r} in the current show")
        bump = runner.bumps.get(name)
        if bump is None or not bump.bumped:
            moved = "no check yet" if bump is None else f"{bump.displacement_px:.2f} px"
            raise ConsoleError(409, f"camera {name} is not bumped (static features moved {moved}); nothing to recover")
        data = self.store.camera_set(runner.spec.camera_set)
        if data is None:
            raise ConsoleError(404, f"camera set {runner.spec.camera_set!r} is gone")
        cam = runner.cameras.camera(name)
        R = bump.R_delta @ cam.R
        t = -R @ cam.center_world  # a turn about the optical centre: the centre stays
        for c in data["cameras"]:
            if c["name"] == name:
                c["R"], c["t"] = R.tolist(), t.tolist()
        self.store.put_camera_set(runner.spec.camera_set, data)
        turn = float(np.degrees(np.linalg.norm(cv2.Rodrigues(bump.R_delta)[0])))
        return {
            "camera": name,
            "camera_set": runner.spec.camera_set,
            "turn_deg": round(turn, 3),
            "note": "saved; start a new show to use the recovered pose",
        }

    def _on_frame(self, frame: ShowFrame) -> None:
        if self.viewer is not None:
            try:
                self.viewer.update(frame)
            except Exception:  # the 3D view must never stop a show
                log.exception("3D view update failed")

    # ----------------------------------------------------------------- jobs

    def build_dictionary_job(
        self, name: str, body_name: str, bvh_files: list[Path], threshold_deg: float, fps: float
    ) -> Job:
        """Retarget uploaded BVH files onto the body and cluster them, on a thread."""
        from estimator.bvh import BvhError, read_bvh
        from estimator.dictionary import build_dictionary
        from estimator.retarget import retarget
        from estimator.skeleton import DEFAULT_POSTURE_JOINTS

        body = self.body(body_name)
        if self.store.asset("dictionary", name) is not None:
            raise ConsoleError(409, f"a dictionary named {name!r} exists; choose another name")
        motions = []
        for f in bvh_files:  # parse before accepting the job, so a bad file is a 422 now
            try:
                motions.append(retarget(read_bvh(f), body.skeleton).resample(fps))
            except (BvhError, ValueError) as exc:
                raise ConsoleError(422, f"{f.name}: {exc}") from None
        job = Job(id=uuid.uuid4().hex[:12], kind="dictionary")
        self.jobs[job.id] = job
        total = sum(m.num_frames for m in motions)
        out = self.settings.data_dir / "dictionaries" / f"{name}.npz"

        def run() -> None:
            try:
                d = build_dictionary(
                    body.skeleton,
                    motions,
                    DEFAULT_POSTURE_JOINTS,
                    math.radians(threshold_deg),
                    lambda i: setattr(job, "progress", i / max(total, 1)),
                )
                out.parent.mkdir(parents=True, exist_ok=True)
                d.save(out)
                meta = {"prototypes": d.num_prototypes, "input_poses": total, "body": body_name}
                self.store.put_asset("dictionary", name, out, meta)
                job.result, job.progress, job.state = {"name": name, **meta}, 1.0, "done"
            except Exception as exc:
                log.exception("dictionary job %s failed", job.id)
                job.state, job.message = "failed", f"{type(exc).__name__}: {exc}"

        threading.Thread(target=run, name=f"job-{job.id}", daemon=True).start()
        return job

    def lenses_path(self, name: str) -> Path:
        """Where an intrinsics-only calibration saves the lenses called `name`."""
        return self.settings.data_dir / "lenses" / f"{name}.json"

    def calibration_job(self, camera_set: str, archive: BinaryIO, intrinsics_only: bool = False) -> Job:
        """Unpack a zip of board images (the `vfs synth-board` layout: board.json and one
        folder per camera) within the upload limits, calibrate on a thread, save the camera
        set (keeping its areas when the cameras are the same) and keep the report in the job.
        A refused archive leaves nothing on disk. Blocking: call it off the event loop.
        `intrinsics_only`: each camera's lens alone, saved as lenses named `camera_set`
        (`lenses_path`; no shared or floor views needed), no camera set written."""
        from app.calibrate import calibrate_folder, calibrate_intrinsics_folder, load_session, save_intrinsics
        from app.console.uploads import UploadError, removed_on_failure, unpack
        from estimator.calibration.intrinsics import CalibrationError

        job = Job(id=uuid.uuid4().hex[:12], kind="calibration")
        folder = self.settings.data_dir / "calibrations" / job.id
        try:
            with removed_on_failure(folder):
                unpack(archive, folder / "upload", self.settings.upload_limits)
                roots = list((folder / "upload").rglob("board.json"))
                if not roots:
                    raise ConsoleError(422, "the archive has no board.json (it names the board and the floor views)")
                root = roots[0].parent
                try:
                    load_session(root)
                except CalibrationError as exc:
                    raise ConsoleError(422, str(exc)) from None
        except UploadError as exc:
            raise ConsoleError(exc.status, exc.message) from None
        job.result = {"folder": root.relative_to(self.settings.data_dir).as_posix()}
        self.jobs[job.id] = job

        def progress(i: int, n: int) -> None:
            job.progress = 0.8 * i / max(n, 1)  # detection; the solve takes the rest

        def seen(camera: str, view: str, det: Any) -> None:  # the page shows the newest detection live
            job.result = job.result | {"latest": {"camera": camera, "view": view, "corners": len(det.ids)}}

        def run() -> None:
            try:
                if intrinsics_only:
                    lenses = calibrate_intrinsics_folder(root, progress, seen)
                    save_intrinsics(lenses, self.lenses_path(camera_set))
                    job.result = {"lenses": camera_set, "folder": job.result["folder"], **lenses.summary()}
                    job.progress, job.state = 1.0, "done"
                    return
                report = calibrate_folder(root, progress, seen)
                data = report.cameras.to_dict()
                old = self.store.camera_set(camera_set)
                if old is not None and {c["name"] for c in old["cameras"]} == {c["name"] for c in data["cameras"]}:
                    data["areas"] = old["areas"]
                self.put_camera_set(camera_set, data)
                job.result = {"camera_set": camera_set, "folder": job.result["folder"], **report.summary()}
                job.progress, job.state = 1.0, "done"
            except (CalibrationError, ConsoleError) as exc:
                job.state, job.message = "failed", str(exc)
            except Exception as exc:
                log.exception("calibration job %s failed", job.id)
                job.state, job.message = "failed", f"{type(exc).__name__}: {exc}"

        threading.Thread(target=run, name=f"job-{job.id}", daemon=True).start()
        return job
