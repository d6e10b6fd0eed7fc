"""What a show runs, as the API takes it and the database stores it: the source (recorded
footage or live cameras), the body, dictionary and camera set by name, the estimator
profile or settings, the posture rate, the plan and the pose outputs."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from app.console.outputs import OutputTarget
from estimator.config import EstimatorConfig
from estimator.numbers import Finite, Integer


class RecordedSourceSpec(BaseModel):
    """Recorded footage: per camera a video file or an image folder."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)  # true booleans, not 0 or "no"
    kind: Literal["recorded"] = Field(description="the source's kind, required: it selects the model")
    paths: dict[str, str] = Field(description="camera name -> video file or image folder")
    loop: bool = Field(True, description="start again at the end (a looping show)")
    preload: bool = Field(
        True,
        description="decode the footage into memory before the show starts (up to 4 GB), so that playback "
        "costs no decoding; false streams from disk (decoding costs milliseconds a frame, docs/performance.md)",
    )
    backgrounds: dict[str, str] = Field(
        default_factory=dict,
        description="camera name -> empty-stage clip; default: background_<cam>.* beside the footage, "
        "else the first frames",
    )
    lossless: bool = Field(
        False,
        description="estimate every frame, however long that takes (not paced at the recording's rate; no frame "
        "set skipped, the posture rate held): a replay whose estimates equal `vfs estimate`'s on the footage; "
        "latencies then measure nothing",
    )
    throttle: dict[str, Annotated[float, Field(gt=0, le=1000)]] = Field(
        default_factory=dict,
        description="camera name -> frames a second it delivers, below the recording's rate: a fault drill (a "
        "camera limited by its cable or exposure), which the dashboard's health panel raises an alarm for",
    )

    @field_validator("paths", "backgrounds")
    @classmethod
    def _usable_paths(cls, v: dict[str, str]) -> dict[str, str]:
        # A control character or a lone surrogate names no usable file: refused here (422),
        # not by the file system later (a 500).
        for camera, path in v.items():
            for text in (camera, path):
                if any(ord(ch) < 32 for ch in text):
                    raise ValueError(f"camera {camera!r}: control characters in {text!r}")
                try:
                    text.encode("utf-8")
                except UnicodeEncodeError:
                    raise ValueError(f"camera {camera!r}: {text!r} is not valid text (a lone surrogate)") from None
        return v

    @model_validator(mode="after")
    def _throttled_cameras_exist(self) -> RecordedSourceSpec:
        unknown = sorted(set(self.throttle) - set(self.paths))
        if unknown:
            raise ValueError(f"throttle names cameras {unknown} that the paths do not have")
        return self


class LiveSourceSpec(BaseModel):
    """Live cameras: per camera an OpenCV device index ("0") or a URL (rtsp://...)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)  # true booleans, not 0 or "no"
    kind: Literal["live"] = Field(description="the source's kind, required: it selects the model")
    devices: dict[str, str]
    backgrounds: dict[str, str] = Field(
        default_factory=dict,
        description="camera name -> empty-stage clip captured before (POST /api/sources/background); default: the "
        "first frames at start, with the stage empty",
    )


class ShowSpec(BaseModel):
    """What a show runs: names of a body, a dictionary and a camera set, the source, and the
    estimator profile (or a config body of settings)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    name: str = Field("show", min_length=1, max_length=100)
    body: str = Field(description="body name (GET /api/bodies)")
    dictionary: str = Field(description="dictionary name (GET /api/dictionaries)")
    camera_set: str = Field(description="camera set name (GET /api/camera-sets)")
    source: RecordedSourceSpec | LiveSourceSpec = Field(discriminator="kind")
    profile: str = Field(
        "best",
        min_length=1,
        max_length=200,
        description="estimator profile (GET /api/profiles); with `config`, the name it is stored under",
    )
    config: EstimatorConfig | None = Field(
        None,
        description="estimator settings instead of a profile's (every field of estimator/config.py; the unnamed "
        "at their defaults); the show is stored with the settings it ran with either way",
    )
    profile_version: Integer | None = Field(
        None, description="set by the console when the show is created: the version of the profile it runs"
    )
    posture_every: Integer = Field(
        1,
        ge=1,
        le=100,
        description="posture on every n-th frame set (1: every frame; the paper: 4); the show raises it up to "
        "max_posture_every when the fit cannot keep up",
    )
    plan: Literal["auto", "process", "thread", "inline"] = Field(
        "auto",
        description="where the cameras' foreground and tracking run beside the fit: auto (as `vfs estimate` "
        "chooses for the cores: a second process on two or more), process, thread, or inline (one frame set "
        "after the other)",
    )
    max_posture_every: Integer = Field(
        4, ge=1, le=100, description="the highest posture interval the show may degrade to before it skips frame sets"
    )
    posture_wait_ms: Finite | None = Field(
        None,
        gt=0,
        le=1000,
        description="null (the default): every posture frame set waits for its fit, as in `vfs estimate`, so the "
        "estimates are the same. A number: the set waits only until it is this old (ms from its capture), then "
        "goes out with the posture before, and the fit, still running on a thread of its own, takes effect on "
        "a later set (its `posture_frame` names the frame it was fitted to). Fewer sets wait behind a long "
        "posture frame, so fewer are skipped, but those fits' postures are older when they go out and differ "
        "from `vfs estimate`'s. A lossless replay always waits.",
    )
    outputs: list[OutputTarget] = Field(
        default_factory=list,
        max_length=16,
        description="UDP receivers of the smoothed pose besides /ws/pose: VMC (Unity, Unreal, Blender receivers) "
        "or Live Link JSON (Unreal); the console's --vmc/--livelink targets are added to every show",
    )
    start_heading_deg: Finite | None = Field(
        None,
        ge=-360,
        le=360,
        description="where she faces as she enters (degrees about +Y, 0 = facing +Z); "
        "default: as the dictionary's standing posture",
    )

    def estimator_config(self) -> EstimatorConfig:
        """The settings the show runs with: its `config` (the profile's, once the console
        has resolved it, `Console.resolve_profile`), with its posture interval and start
        heading."""
        if self.config is None:
            raise ValueError(f"show spec {self.name!r}: its profile {self.profile!r} was not resolved to settings")
        return self.config.model_copy(
            update={"posture_every": self.posture_every, "initial_heading_deg": self.start_heading_deg}
        )
