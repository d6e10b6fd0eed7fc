"""Algorithm parameters (configs/estimator.yaml), the paper's values as defaults.

Angles in degrees and lengths in metres or pixels here, at the edge; the stages convert.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from estimator.fileformat import describe_validation_error


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SilhouetteConfig(_Frozen):
    threshold: float = Field(12.0, gt=0, description="grey levels of |frame - background| that count as foreground")
    shadow_ratio_min: float = Field(0.4, gt=0, le=1, description="frame/background ratio range of cast shadows")
    shadow_ratio_max: float = Field(0.9, gt=0, le=1)
    shadow_texture_min: float = Field(2.0, ge=0, description="grey levels: floor texture needed to confirm a shadow")
    shadow_correlation_min: float = Field(0.3, ge=-1, le=1, description="shadows keep the floor's texture (NCC)")
    open_px: int = Field(2, ge=0, description="opening radius (removes speckle)")
    close_px: int = Field(5, ge=0, description="closing radius (fills holes)")
    adapt_rate: float = Field(0.01, ge=0, le=1, description="background update per frame where no one stands")
    adapt_every: int = Field(
        4, ge=1, description="adapt on every n-th frame only, at n times the rate (the same drift, less cost)"
    )
    background_frames: int = Field(30, ge=1, description="frames averaged into the initial background")
    roi_margin_px: int = Field(
        48,
        ge=0,
        description="difference only within the last silhouette's box grown by this many pixels (0: the whole "
        "frame every frame); the whole frame again when the silhouette reaches the box's edge or is gone from it",
    )
    full_frame_every: int = Field(
        10, ge=1, description="frames between whole-frame differences while the box is used (someone else entering)"
    )


class TrackingConfig(_Frozen):
    max_corners: int = Field(120, ge=8)
    min_corners: int = Field(25, ge=4, description="re-seed below this many inliers")
    quality: float = Field(0.01, gt=0, lt=1)
    min_distance_px: float = Field(4.0, gt=0)
    window_px: int = Field(15, ge=5, description="KLT window")
    pyramid_levels: int = Field(2, ge=0)
    ransac_px: float = Field(1.5, gt=0, description="affine RANSAC inlier threshold")
    crop_margin_px: int = Field(
        0,
        ge=0,
        description="KLT on the points' box grown by this many pixels instead of the whole frame (0: whole frame; "
        "the crop builds smaller pyramids, so tracking costs less, but it was measured less accurate, "
        "docs/experiments.md)",
    )
    lost_after: int = Field(5, ge=1, description="frames without enough points or foreground before a camera is lost")
    min_silhouette_px: int = Field(1500, ge=1, description="foreground area that starts tracking (paper 4.3)")
    offset_gain: float = Field(0.5, ge=0, le=1, description="how fast the silhouette fit corrects the KLT mean")


def _faces_keep_a_body(v: int) -> int:
    if 0 < v < 100:
        raise ValueError("must be 0 (the matching mesh) or >= 100 faces (fewer do not keep a body shape)")
    return v


#: A face count a mesh is decimated to: 0 (not decimated) or at least 100.
FaceCount = Annotated[int, AfterValidator(_faces_keep_a_body)]


class SearchConfig(_Frozen):
    """The local search and the silhouette matching (paper 4, 4.1, 4.2)."""

    d1_max_deg: float = Field(60.0, gt=0, le=180, description="candidates within this d1 of the last estimate")
    n_candidates: int = Field(
        60, ge=1, description="n: candidates kept after sorting by d2 (more: a wider search, each one a silhouette)"
    )
    tree_step: int = Field(3, ge=1, description="t: every t-th candidate forms the first level")
    tree_top: int = Field(3, ge=1, description="k: first-level postures whose subtrees are searched")
    shift_px: int = Field(4, ge=0, description="shifts D = [-s, s]^2 at the matching resolution")
    successor_s: float = Field(
        0.3,
        ge=0,
        description="beyond the paper: also try the postures that followed the last one in the recordings "
        "within this many seconds, so fast changes are reached in one posture frame (0: off)",
    )
    max_successors: int = Field(30, ge=0, description="at most this many such postures (the most frequent)")
    matching_scale: float = Field(
        0.5, gt=0, le=1, description="matching resolution / camera resolution (higher: finer limbs, costlier views)"
    )
    similarity: Literal["paper", "iou"] = Field(
        "paper",
        description="silhouette similarity: paper (eq. 4-5, rho_in - rho_out) or iou (intersection over union of "
        "the candidate's and the observed silhouette in R; beyond the paper: it weighs a missing limb and an "
        "extra one alike, where eq. 5 lets a missing one cost less; docs/estimation.md)",
    )
    contour_weight: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="beyond the paper: w in (1 - w) * similarity + w * contour term, the truncated chamfer "
        "agreement of the candidate's and the observed outline at the chosen shift (estimator/posture/contour.py; "
        "thin limbs count for more; each view costs more; 0: off, the paper)",
    )
    contour_px: int = Field(4, ge=1, le=16, description="the contour term's truncation tau, matching pixels")
    exhaustive: bool = Field(False, description="score every candidate (for tests and studies)")
    fused: bool = Field(
        True,
        description="with the raster renderer, render and score in one compiled call (false: draw masks, then "
        "match them; the same numbers, slower; the benchmark's baseline)",
    )
    matching_faces: FaceCount = Field(
        0,
        ge=0,
        description="candidate silhouettes are drawn with the body's matching mesh decimated further to about "
        "this many faces (0: the matching mesh as built, about 2000 faces as in the paper); fewer faces cost less "
        "a view and lose limb detail (docs/experiments.md)",
    )


class HeadingConfig(_Frozen):
    """Beyond the paper: matching postures at whatever heading she has (estimator/heading.py)."""

    mode: Literal["free", "recorded"] = Field(
        "free",
        description="free = postures are matched at whatever heading she has (each candidate turned to face "
        "where she faced); recorded = only at the headings of the recordings (the paper)",
    )
    step_deg: float = Field(
        5.0, ge=0, le=45, description="free heading: the winner is also tried this many degrees apart (0: off)"
    )
    steps: int = Field(
        2,
        ge=1,
        le=6,
        description="free heading: the winner is tried at +-1 .. +-steps steps (more: faster turns followed, more "
        "views a posture frame)",
    )
    initial_headings: int = Field(9, ge=1, le=361, description="free heading: headings tried at the start")
    initial_range_deg: float = Field(
        60.0,
        ge=0,
        le=180,
        description="free heading: they span the standing posture's recorded heading +- this (front and back "
        "look alike in silhouettes, so the show's start heading is the prior, as in paper 4.3)",
    )
    sweep_deg: float = Field(
        60.0,
        ge=0,
        le=180,
        description="free heading: with each whole-dictionary pass the winner is also tried turned by +-1/2 and +-1 "
        "times this, kept only when better by global_pass.margin, so that a heading that drifted is put right "
        "(0: off)",
    )


class GlobalPassConfig(_Frozen):
    """Beyond the paper: a coarse search of the whole dictionary now and then, so a lost track recovers."""

    every_s: float = Field(
        0.1,
        ge=0,
        description="this often, also search the whole dictionary coarsely (one representative per cluster, then "
        "the members of the best clusters); more often: faster recovery, more views a second (0: never)",
    )
    clusters: int = Field(
        96,
        ge=1,
        description="clusters of the whole-dictionary search (at most one per prototype); more clusters keep a "
        "pose that covers a small part of the silhouette (an arm held out) in a cluster of its own, at the cost "
        "of more representatives to score",
    )
    cluster_min: int = Field(
        4,
        ge=1,
        description="a smaller dictionary gets fewer clusters, at least this many prototypes each on average, so "
        "that scoring the representatives stays a fraction of the dictionary",
    )
    top: int = Field(3, ge=1, description="best-scoring clusters whose members are searched")
    members: int = Field(
        31,
        ge=1,
        description="members searched per best cluster: the ones nearest to its representative by d2 (all when "
        "the cluster is smaller)",
    )
    rep_faces: FaceCount = Field(
        500,
        ge=0,
        description="the cluster representatives are scored with the matching mesh decimated to about this many "
        "faces (they are only ranked among themselves, and fewer faces cost proportionally less); 0: with the "
        "matching mesh itself",
    )
    initial: bool = Field(
        True,
        description="on the first posture frame, run the whole-dictionary pass at once (unsplit), so that a "
        "performer who is not in the standing posture when tracking starts is found without waiting a pass",
    )
    split: bool = Field(
        True,
        description="score the cluster representatives on one posture frame and search the best clusters' members "
        "(and the heading sweep) on the next, so that no frame pays for the whole pass (p99 latency)",
    )
    margin: float = Field(
        0.03,
        ge=0,
        description="the whole-dictionary winner replaces the local one only when its summed score is higher by "
        "this much (silhouettes are ambiguous; the local search carries her continuity)",
    )


class BeyondConfig(_Frozen):
    """Beyond the paper: postures between and across the dictionary's (estimator/posture/beyond.py)."""

    blend_candidates: int = Field(
        0,
        ge=0,
        description="after the search, the winner's posture is blended (every joint's rotation slerped, heading "
        "included) towards each of this many best-scoring other local candidates by each of blend_fractions, and "
        "the best-scoring blend kept (each candidate costs len(blend_fractions) views; 0: off)",
    )
    blend_fractions: tuple[float, ...] = Field(
        (0.25, 0.5, 0.75),
        min_length=1,
        description="how far each blend goes from the winner towards the other candidate (each in (0, 1))",
    )
    arm_donors: int = Field(
        0,
        ge=0,
        description="after the search, each arm of the winner is tried with the same arm of this many of the "
        "best-scoring other local candidates, and the best variant kept (two views per donor; 0: off)",
    )
    arm_distinct_deg: float = Field(
        0.0,
        ge=0,
        le=90,
        description="a donor whose arm is within this angle (the largest over the arm's joints) of the arm tried "
        "already, or of one tried before it, is left out: neighbouring candidates often hold the same arm, and "
        "each donor costs two views (0: every donor)",
    )
    arm_bases: int = Field(
        1,
        ge=1,
        description="with arm_donors, the arms of the winner and of this many - 1 best other local candidates "
        "are recombined, and the best result kept (1: the winner's alone; each base costs the donors again)",
    )
    arm_spread: int = Field(
        0,
        ge=0,
        description="after the search (and arm recombination), each arm is also tried with the arms of this many "
        "prototypes spread over every arm in the dictionary (farthest apart), then with the arm_near arms nearest "
        "the best so far: an arm that moves on its own (a wave begun while she walks) is in no local candidate "
        "(two views per arm; 0: off)",
    )
    arm_near: int = Field(
        12,
        ge=0,
        description="with arm_spread, how many of the dictionary's arms nearest the best arm so far are tried "
        "after the spread ones, each more than arm_near_spacing_m from the others (0: the spread ones alone)",
    )
    arm_near_spacing_m: float = Field(
        0.03,
        gt=0,
        le=0.5,
        description="metres: with arm_near, the least distance between two arms tried (their joints, relative to "
        "the shoulder): larger reaches further from the best arm, smaller looks closer",
    )
    refine_steps_deg: tuple[float, ...] = Field(
        (),
        description="after the search (and arm recombination), each of refine_joints is turned by +- each of "
        "these angles in turn about its three local axes, and the turns that raise the summed score kept (empty: "
        "off)",
    )
    refine_joints: tuple[str, ...] = Field(
        ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm"),
        min_length=1,
        description="the joints refine_steps_deg turns (names of the body's rig)",
    )
    full_every_s: float = Field(
        0.0,
        ge=0,
        description="seconds between the full searches of arm_donors and arm_spread; on the posture frames "
        "between, each arm starts from the last posture frame's arm and only the arm_near arms nearest it are "
        "tried (a few views instead of tens): cheaper, but an arm that jumps further than its near arms between "
        "two posture frames waits for the next full search (0: the full search on every posture frame)",
    )
    carry_within_s: float = Field(
        0.015,
        ge=0,
        description="with full_every_s, the arms are carried only from a posture frame at most this many seconds "
        "before: further apart an arm may have moved past its near arms, and the full search runs (at 100 fps the "
        "default carries on every frame and not at every 2nd or 4th; larger carries further, cheaper and riskier)",
    )
    clear_score: float = Field(
        1.0,
        ge=-1,
        le=1,
        description="a winner whose mean per-camera score is at least this is kept as it is, and the steps above "
        "are skipped for the frame: where the silhouettes already agree they rarely find a better posture, and "
        "they cost most of a posture frame; lower: cheaper, and the steps help on fewer frames (1: never skip). "
        "Never skipped: the first posture frame and, with full_every_s, posture frames at most carry_within_s "
        "apart (posture on every frame), whose full searches put the carried arms right",
    )
    stop_when_clear: bool = Field(
        False,
        description="on the frames the gate may spare (clear_score), the steps also stop as soon as one leaves "
        "the fit clear: after the blending or the arm recombination, a fit whose mean per-camera score reaches "
        "clear_score skips the steps after it (cheaper where the blend or a runner-up's arm was all it lacked; "
        "false: a frame in doubt runs every step)",
    )

    @field_validator("refine_steps_deg")
    @classmethod
    def _turns_are_angles(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0 < a <= 90 for a in v):
            raise ValueError(f"every step must be in (0, 90] degrees, got {list(v)}")
        return v

    @field_validator("blend_fractions")
    @classmethod
    def _fractions_between(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0 < t < 1 for t in v):
            raise ValueError(
                f"every fraction must be in (0, 1) (0 is the winner, 1 the other candidate), got {list(v)}"
            )
        return v


#: Where the fields that `search` held before it was split went (old name -> new path), so
#: that an older config file gets an error that says what to write instead.
MOVED_SEARCH_FIELDS: dict[str, str] = {
    "heading": "heading.mode",
    "heading_step_deg": "heading.step_deg",
    "heading_steps": "heading.steps",
    "initial_headings": "heading.initial_headings",
    "initial_heading_range_deg": "heading.initial_range_deg",
    "heading_sweep_deg": "heading.sweep_deg",
    "global_every_s": "global_pass.every_s",
    "global_clusters": "global_pass.clusters",
    "global_cluster_min": "global_pass.cluster_min",
    "global_top": "global_pass.top",
    "global_members": "global_pass.members",
    "global_rep_faces": "global_pass.rep_faces",
    "global_initial": "global_pass.initial",
    "global_split": "global_pass.split",
    "global_margin": "global_pass.margin",
    "blend_candidates": "beyond.blend_candidates",
    "blend_fractions": "beyond.blend_fractions",
    "arm_donors": "beyond.arm_donors",
    "arm_bases": "beyond.arm_bases",
    "refine_steps_deg": "beyond.refine_steps_deg",
    "refine_joints": "beyond.refine_joints",
}


class SmoothingConfig(_Frozen):
    start_d1_deg: float = Field(25.0, gt=0, description="start playing when the estimate is this close to frame 0")
    window_s: float = Field(1.0, gt=0, description="look-ahead of the playhead matched against estimates")
    gain: float = Field(2.0, ge=0, description="1/s: how fast the playback rate pulls the playhead to the match")
    max_rate: float = Field(2.5, gt=1, description="fastest playback relative to the recording")
    lost_d1_deg: float = Field(35.0, gt=0, description="an estimate this far from the window is out of order")
    lost_s: float = Field(0.5, gt=0, description="out of order this long: jump to the best match anywhere")


class EstimatorConfig(_Frozen):
    """Everything the pipeline needs besides body, dictionary and cameras."""

    posture_every: int = Field(4, ge=1, description="estimate posture on every n-th frame (paper: 4)")
    initial_heading_deg: float | None = Field(
        None,
        description="heading (degrees about +Y, 0 = facing +Z) the performer faces when the show starts; "
        "default: the heading the standing posture was recorded with",
    )
    initial_posture: Literal["first", "search"] = Field(
        "first",
        description="first: start from the recording's first posture (the show's standing start, paper 4.3); "
        "search: score every prototype once at the start",
    )
    renderer: Literal["raster", "pyrender"] = "raster"
    silhouette: SilhouetteConfig = SilhouetteConfig()
    tracking: TrackingConfig = TrackingConfig()
    search: SearchConfig = SearchConfig()
    heading: HeadingConfig = HeadingConfig()
    global_pass: GlobalPassConfig = GlobalPassConfig()
    beyond: BeyondConfig = BeyondConfig()
    smoothing: SmoothingConfig = SmoothingConfig()

    @model_validator(mode="before")
    @classmethod
    def _moved_fields(cls, data: Any) -> Any:
        search = data.get("search") if isinstance(data, dict) else None
        if isinstance(search, dict):
            moved = [f"search.{k} is now {MOVED_SEARCH_FIELDS[k]}" for k in search if k in MOVED_SEARCH_FIELDS]
            if moved:
                raise ValueError("settings moved out of search: " + "; ".join(moved))
        return data


class ConfigError(ValueError):
    """An invalid configuration file; names the file and field."""


def load_config(path: str | Path | None = None, **overrides: object) -> EstimatorConfig:
    """Read an estimator config (YAML); None gives the defaults. Top-level overrides win. A
    `profile:` block (a profile file's name, version and description, app/profiles.py) is
    not a setting and is left out."""
    data: dict = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"estimator config {p} does not exist")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: not valid YAML: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: an estimator config is a mapping of settings, got {type(data).__name__}")
        data.pop("profile", None)
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return EstimatorConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(describe_validation_error(str(path or "config"), "estimator config", exc)) from None
