"""Scenario files (YAML in configs/scenarios/): who performs what, on which stage, how real.

A scenario is parsed into frozen pydantic models; `motion_for` turns its motion section
into a posture sequence of the body's rig (procedural choreography or retargeted BVH).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.spatial.transform import Rotation

from estimator.body import Phenotype
from estimator.bvh import read_bvh
from estimator.fileformat import describe_validation_error
from estimator.heading import root_heading
from estimator.retarget import Motion, retarget
from estimator.skeleton import Skeleton
from estimator.synth.choreography import Choreography, Gait, Step, default_runway, generate
from estimator.synth.render import Realism
from estimator.synth.stage import StageSpec

log = logging.getLogger(__name__)


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BodyConfig(_Frozen):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)  # numbers, not booleans
    gender: float = Field(0.0, ge=0, le=1)
    age: float = Field(0.5, ge=0, le=1)
    muscle: float = Field(0.5, ge=0, le=1)
    weight: float = Field(0.5, ge=0, le=1)
    height: float = Field(0.5, ge=0, le=1)
    proportions: float = Field(0.5, ge=0, le=1)
    match_faces: int = Field(2000, ge=100, le=100_000)

    def phenotype(self) -> Phenotype:
        return Phenotype(self.gender, self.age, self.muscle, self.weight, self.height, self.proportions)


class StepConfig(_Frozen):
    walk_to: Annotated[list[float], Field(min_length=2, max_length=2)] | None = None
    pose: str | None = None
    hold_s: float = Field(1.5, gt=0)
    turn_deg: float | None = None
    wait_s: float | None = Field(None, gt=0)


class GaitConfig(_Frozen):
    speed_mps: float = Field(1.1, gt=0, le=3)
    stride_s: float = Field(1.05, gt=0.3, le=3)
    hip_swing_deg: float = Field(22.0, ge=0, le=60)
    knee_swing_deg: float = Field(45.0, ge=0, le=90)
    arm_swing_deg: float = Field(16.0, ge=0, le=60)
    elbow_deg: float = Field(12.0, ge=0, le=120)
    pelvis_yaw_deg: float = Field(5.0, ge=0, le=30)
    bob_m: float = Field(0.02, ge=0, le=0.1)
    arms_out_deg: float = Field(0.0, ge=-20, le=40)


class ProceduralConfig(_Frozen):
    """The built-in choreography; with no steps, the default runway (paper Fig. 5b)."""

    start: Annotated[list[float], Field(min_length=2, max_length=2)] = [1.5, 0.4]
    start_heading_deg: float = 0.0
    steps: list[StepConfig] = Field(default_factory=list)
    gait: GaitConfig = GaitConfig()
    poses: Annotated[list[str], Field(min_length=2, max_length=2)] = ["hand_on_hip", "weight_shift"]
    pose_gain: float = Field(1.0, gt=0, le=2)
    pose_jitter_deg: float = Field(0.0, ge=0, le=30)
    pose_seed: int = 0


class BvhSegment(_Frozen):
    """A time range of one recording. `turn_deg` turns it about the vertical (counter-
    clockwise seen from above) relative to the heading the previous segment ended with."""

    path: str
    start_s: float = Field(0.0, ge=0)
    end_s: float | None = Field(None, gt=0)
    joint_map: str | None = None
    unit: str | None = None
    turn_deg: float = 0.0


class BvhMotionConfig(_Frozen):
    """Recorded motion: segments played one after the other, placed on the stage.

    The first segment starts at `start` (x, z metres) turned by `yaw_deg`; each later one
    continues where and in the heading the previous one ended, cross-faded over `blend_s`
    seconds (slerp of every joint, linear root), so the performance has no jump a person
    could not make. `blend_s: 0` keeps hard cuts.
    """

    segments: Annotated[list[BvhSegment], Field(min_length=1)]
    start: Annotated[list[float], Field(min_length=2, max_length=2)] = [1.5, 1.0]
    yaw_deg: float = 0.0
    blend_s: float = Field(0.5, ge=0, le=5)


class MotionConfig(_Frozen):
    procedural: ProceduralConfig | None = None
    bvh: BvhMotionConfig | None = None

    @model_validator(mode="after")
    def _one(self) -> MotionConfig:
        if (self.procedural is None) == (self.bvh is None):
            raise ValueError("motion needs exactly one of 'procedural' or 'bvh'")
        return self


class StageConfig(_Frozen):
    width_m: float = Field(3.0, gt=0)
    length_m: float = Field(10.0, gt=0)
    pairs: list[int] = [0, 1, 2]
    num_pairs: int = Field(3, ge=1, le=3)
    side_offset_m: float = Field(2.5, gt=0)
    back_offset_m: float = 2.2
    camera_height_m: float = Field(2.0, gt=0)
    hfov_deg: float = Field(64.0, gt=10, lt=150)
    image_size: Annotated[list[int], Field(min_length=2, max_length=2)] = [640, 480]
    fps: float = Field(100.0, gt=0)
    facing_pairs: bool = False

    def spec(self) -> StageSpec:
        d = self.model_dump()
        d["pairs"] = tuple(d["pairs"])
        d["image_size"] = tuple(d["image_size"])
        return StageSpec(**d)


class RealismConfig(_Frozen):
    texture: bool = True
    clutter: bool = True
    shading: bool = True
    shadows: bool = True
    shadow_ratio: float = Field(0.6, gt=0, le=1)
    noise_sigma: float = Field(2.0, ge=0)
    flicker: float = Field(0.02, ge=0, le=0.5)
    motion_blur_subframes: int = Field(0, ge=0, le=16)
    exposure_s: float = Field(0.008, gt=0)
    light_dir: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.35, -1.0, 0.25]

    def realism(self) -> Realism:
        d = self.model_dump()
        d["light_dir"] = tuple(d["light_dir"])
        return Realism(**d)


class Scenario(_Frozen):
    """A synthetic performance. Times in seconds, lengths in metres, angles in degrees."""

    name: str = Field(min_length=1)
    seed: int = 0
    duration_s: float | None = Field(None, gt=0)
    background_s: float = Field(1.0, gt=0)
    body: BodyConfig = BodyConfig()
    motion: MotionConfig = MotionConfig(procedural=ProceduralConfig())
    stage: StageConfig = StageConfig()
    realism: RealismConfig = RealismConfig()


class ScenarioError(ValueError):
    """An invalid scenario file; the message names the file and each bad field."""


def load_scenario(path: str | Path) -> tuple[Scenario, Path]:
    """Parse a scenario file; returns it and the folder its relative paths refer to."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scenario file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    try:
        return Scenario.model_validate(data), path.parent
    except ValidationError as exc:
        raise ScenarioError(describe_validation_error(str(path), "scenario", exc)) from None


def choreography_of(cfg: ProceduralConfig, stage: StageConfig) -> Choreography:
    gait = Gait(**cfg.gait.model_dump())
    if not cfg.steps:
        base = default_runway(stage.length_m, stage.width_m / 2, tuple(cfg.poses))
        return Choreography(
            base.start,
            base.start_heading_deg,
            base.steps,
            gait,
            base.blend_s,
            cfg.pose_gain,
            cfg.pose_jitter_deg,
            cfg.pose_seed,
        )
    steps = tuple(
        Step(
            walk_to=(s.walk_to[0], s.walk_to[1]) if s.walk_to is not None else None,
            pose=s.pose,
            hold_s=s.hold_s,
            turn_deg=s.turn_deg,
            wait_s=s.wait_s,
        )
        for s in cfg.steps
    )
    start = (cfg.start[0], cfg.start[1])
    return Choreography(
        start, cfg.start_heading_deg, steps, gait, 0.4, cfg.pose_gain, cfg.pose_jitter_deg, cfg.pose_seed
    )


def _resolve(path: str, base_dir: Path) -> Path:
    p = Path(path).expanduser()
    if p.is_absolute():
        return p
    for candidate in (base_dir / p, Path.cwd() / p):
        if candidate.exists():
            return candidate
    return base_dir / p


def place_motion(motion: Motion, start_xz: tuple[float, float], yaw_deg: float) -> Motion:
    """Rotate a motion about the vertical through its first root position, then move that
    position to `start_xz` (metres) on the floor."""
    R = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    root = motion.root_positions.copy()
    origin = root[0].copy()
    origin[1] = 0.0
    root = (root - origin) @ R.T
    root[:, 0] += start_xz[0]
    root[:, 2] += start_xz[1]
    rots = motion.local_rotations.copy()
    rots[:, 0] = R @ rots[:, 0]
    return Motion(rots, root, motion.frame_time, motion.source)


def heading_deg(root_rotation: np.ndarray) -> float:
    """Heading (degrees about +Y) of the rig's forward axis (+Z) under a root rotation."""
    return float(np.degrees(root_heading(root_rotation)))


def append_blended(first: Motion, second: Motion, blend_frames: int, turn_deg: float = 0.0) -> Motion:
    """`first` then `second`, the second turned to continue the first's final heading (plus
    `turn_deg`) and overlapped with the first's last `blend_frames` frames, cross-faded with a
    smoothstep weight. Both motions must have the same frame time."""
    if abs(first.frame_time - second.frame_time) > 1e-9:
        raise ValueError(f"frame times differ: {first.frame_time} s and {second.frame_time} s")
    nb = int(min(max(blend_frames, 0), first.num_frames - 1, second.num_frames - 1))
    anchor = first.num_frames - 1 - nb if nb > 0 else first.num_frames - 1
    yaw = heading_deg(first.local_rotations[anchor, 0]) - heading_deg(second.local_rotations[0, 0]) + turn_deg
    xz = (float(first.root_positions[anchor, 0]), float(first.root_positions[anchor, 2]))
    placed = place_motion(second, xz, yaw)
    # place_motion keeps the second's own hip height; only x and z are moved.
    rots = [first.local_rotations[: first.num_frames - nb]]
    roots = [first.root_positions[: first.num_frames - nb]]
    if nb > 0:
        w = (np.arange(nb) + 0.5) / nb
        w = w * w * (3.0 - 2.0 * w)
        a_rot = first.local_rotations[-nb:]
        b_rot = placed.local_rotations[:nb]
        # Per-frame slerp from a to b: a * exp(w * log(a^T b)).
        rel = Rotation.from_matrix(np.einsum("fjba,fjbc->fjac", a_rot, b_rot).reshape(-1, 3, 3)).as_rotvec()
        step = Rotation.from_rotvec(rel * np.repeat(w, a_rot.shape[1])[:, None]).as_matrix()
        rots.append(np.einsum("fjab,fjbc->fjac", a_rot, step.reshape(a_rot.shape)))
        roots.append((1 - w)[:, None] * first.root_positions[-nb:] + w[:, None] * placed.root_positions[:nb])
    rots.append(placed.local_rotations[nb:])
    roots.append(placed.root_positions[nb:])
    return Motion(np.concatenate(rots), np.concatenate(roots), first.frame_time, f"{first.source};{second.source}")


def cross_fade_frames(cfg: BvhMotionConfig, fps: float, base_dir: Path = Path(".")) -> np.ndarray:
    """(F,) bool over the frames of the performance `motion_for` makes at `fps`: True where
    a segment is cross-faded in over the previous one's end (`append_blended`). Counted from
    the segments' time ranges as `motion_for` cuts them, so every segment's `end_s` must lie
    within its recording (`motion_for` clips it otherwise); a segment without one plays to
    the recording's end, whose length is read from the file (relative to `base_dir`)."""
    nb = round(cfg.blend_s * fps)
    inside: list[bool] = []
    for k, seg in enumerate(cfg.segments):
        if seg.end_s is None:
            src = read_bvh(_resolve(seg.path, base_dir), unit=seg.unit)
            # As Motion.resample counts the frames of the recording at `fps`.
            end = int(np.floor((src.num_frames - 1) * src.frame_time * fps + 1e-9)) + 1
        else:
            end = round(seg.end_s * fps)
        n = end - round(seg.start_s * fps)
        overlap = min(nb, len(inside) - 1, n - 1) if k and nb > 0 else 0
        # The previous part's last `overlap` frames become the cross-fade; the rest of this part follows.
        inside[len(inside) - overlap :] = [True] * overlap
        inside += [False] * (n - overlap)
    return np.array(inside, dtype=bool)


def motion_for(scenario: Scenario, skeleton: Skeleton, hb: float, base_dir: Path) -> Motion:
    """The scenario's performance as a rig motion at the stage's frame rate."""
    fps = scenario.stage.fps
    if scenario.motion.procedural is not None:
        motion = generate(choreography_of(scenario.motion.procedural, scenario.stage), skeleton, hb, fps)
    else:
        cfg = scenario.motion.bvh
        assert cfg is not None  # guaranteed by MotionConfig's validator
        parts: list[Motion] = []
        for seg in cfg.segments:
            path = _resolve(seg.path, base_dir)
            if not path.is_file():
                raise FileNotFoundError(f"scenario {scenario.name!r}: BVH file {seg.path} not found (looked at {path})")
            src = read_bvh(path, unit=seg.unit)
            m = retarget(src, skeleton, seg.joint_map).resample(fps)
            a = round(seg.start_s * fps)
            b = m.num_frames if seg.end_s is None else min(m.num_frames, round(seg.end_s * fps))
            if b <= a:
                raise ValueError(
                    f"BVH segment {seg.path}: start_s..end_s selects no frames ({m.num_frames / fps:.2f} s long)"
                )
            parts.append(Motion(m.local_rotations[a:b], m.root_positions[a:b], m.frame_time, str(path)))
        motion = place_motion(parts[0], (cfg.start[0], cfg.start[1]), cfg.yaw_deg + cfg.segments[0].turn_deg)
        for part, seg in zip(parts[1:], cfg.segments[1:], strict=True):
            motion = append_blended(motion, part, round(cfg.blend_s * fps), seg.turn_deg)
    if scenario.duration_s is not None:
        n = round(scenario.duration_s * fps)
        motion = Motion(motion.local_rotations[:n], motion.root_positions[:n], motion.frame_time, motion.source)
    return motion
