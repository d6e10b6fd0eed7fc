"""Per-frame data: what goes into the pipeline and what comes out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.skeleton import check_shape
from estimator.tracking import TrackState


@dataclass(frozen=True)
class FrameSet:
    """Synchronised grey images of all cameras.

    Attributes:
        frame: frame number.
        t: seconds, capture time.
        images: camera name -> (H, W) uint8 grey image.
    """

    frame: int
    t: float
    images: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        for name, img in self.images.items():
            if img.dtype != np.uint8 or img.ndim != 2:
                raise ValueError(f"FrameSet: camera {name}: expected (H, W) uint8 grey, got {img.dtype} {img.shape}")


@dataclass(frozen=True)
class Observation:
    """A frame set's per-camera results, before position and posture (`Pipeline.observe`).

    Attributes:
        frame_set: the frame set observed.
        masks: camera name -> (H, W) bool foreground.
        matching_masks: camera name -> the foreground at the matching resolution, (h, w) bool.
        states: camera name -> the tracker's result.
        started: camera name -> (2,) pixels, the offset from the tracked points' mean to the
            silhouette's centre for cameras whose tracking started on this frame.
        timings_ms: "foreground", "tracking" -> milliseconds.
    """

    frame_set: FrameSet
    masks: dict[str, np.ndarray]
    matching_masks: dict[str, np.ndarray]
    states: dict[str, TrackState]
    started: dict[str, np.ndarray]
    timings_ms: dict[str, float]


@dataclass(frozen=True)
class FrameFit:
    """A frame set's position and posture, before smooth motion (`Pipeline.fit`); all that
    `Pipeline.finish` needs, copied, so the next frame can be fitted while this one is
    finished.

    Attributes:
        frame, t: as in the frame set (seconds).
        position: (3,) metres, world, G on the plane H, or None before initialisation.
        posture_index: the dictionary prototype (None before the first estimate).
        yaw: radians about +Y applied to the prototype's root.
        rotations: (J, 4) wxyz local rotations of the posture where they are not the
            prototype's own (blending, `search.blend_candidates`; arm recombination,
            `search.arm_donors`), else None.
        posture_estimated: whether a posture fit took effect on this frame (its own,
            or one a live show did not wait for: `posture_frame`).
        score, camera_scores: the last search's similarities (total, per camera).
        area: name of the camera area used.
        tracking: camera name -> tracked target pixel (2,) or None.
        timings_ms: stage name -> milliseconds so far.
        posture_frame: the frame whose images the posture was fitted to (this one, an
            earlier one it was carried from, or one whose fit took effect late, where a
            live show did not wait for it); None before the first fit.
    """

    frame: int
    t: float
    position: np.ndarray | None
    posture_index: int | None
    yaw: float
    rotations: np.ndarray | None
    posture_estimated: bool
    score: float | None
    camera_scores: dict[str, float]
    area: str | None
    tracking: dict[str, np.ndarray | None]
    timings_ms: dict[str, float]
    posture_frame: int | None = None

    def __post_init__(self) -> None:
        if self.position is not None:
            check_shape("FrameFit.position", self.position, (3,))


@dataclass(frozen=True)
class Estimate:
    """The pipeline's output for one frame set.

    Attributes:
        frame, t: as in the frame set (seconds).
        position: (3,) metres, world: the body centre G on the plane H (x, h_b, z), or None
            before initialisation.
        posture_index: the dictionary prototype (None before the first posture estimate);
            with arm recombination (`search.arm_donors`) the one whose torso and legs the
            posture has, and `rotations` and `joints` may carry other prototypes' arms;
            with blending (`search.blend_candidates`) the one the blend started from.
        posture_estimated: whether the posture was estimated on this frame (paper: every
            4th) or carried over; where a live show did not wait for a fit, the frame it
            took effect on (`posture_frame` says which frame it was fitted to).
        score: total similarity, sum over cameras of rho_in - rho_out.
        camera_scores: camera name -> its similarity.
        rotations: (J, 4) local rotations of the estimate, quaternions wxyz.
        joints: (J, 3) metres, world, joint positions of the estimate.
        smoothed_rotations: (J, 4) wxyz, the re-timed recorded motion (paper 6.1).
        smoothed_joints: (J, 3) metres, world, joints of the smoothed posture at G.
        playhead: fractional frame of the recorded sequence being played.
        area: name of the camera area used.
        tracking: camera name -> tracked target pixel (2,) or None.
        timings_ms: stage name -> milliseconds.
        posture_frame: the frame whose images the posture was fitted to (this one, an
            earlier one it was carried from, or one whose fit took effect late, where a
            live show did not wait for it); None before the first fit.
    """

    frame: int
    t: float
    position: np.ndarray | None
    posture_index: int | None
    posture_estimated: bool
    score: float | None
    camera_scores: dict[str, float]
    rotations: np.ndarray | None
    joints: np.ndarray | None
    smoothed_rotations: np.ndarray | None
    smoothed_joints: np.ndarray | None
    playhead: float | None
    area: str | None
    tracking: dict[str, np.ndarray | None] = field(default_factory=dict)
    timings_ms: dict[str, float] = field(default_factory=dict)
    posture_frame: int | None = None

    def __post_init__(self) -> None:
        if self.position is not None:
            check_shape("Estimate.position", self.position, (3,))
        for name in ("rotations", "smoothed_rotations"):
            v = getattr(self, name)
            if v is not None:
                check_shape(f"Estimate.{name}", v, (None, 4))
        for name in ("joints", "smoothed_joints"):
            v = getattr(self, name)
            if v is not None:
                check_shape(f"Estimate.{name}", v, (None, 3))


def same_estimates(a: Estimate, b: Estimate) -> bool:
    """Whether two estimates hold the same numbers to the bit (timings aside): frame, area,
    prototype, posture flag, position, rotations, joints, smoothed joints and every
    camera's tracked target. How a distributed or replayed run is checked against one
    process."""

    def eq(x: np.ndarray | None, y: np.ndarray | None) -> bool:
        return (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))

    return (
        a.frame == b.frame
        and a.area == b.area
        and a.posture_index == b.posture_index
        and a.posture_estimated == b.posture_estimated
        and eq(a.position, b.position)
        and eq(a.rotations, b.rotations)
        and eq(a.joints, b.joints)
        and eq(a.smoothed_joints, b.smoothed_joints)
        and a.tracking.keys() == b.tracking.keys()
        and all(eq(a.tracking[n], b.tracking[n]) for n in a.tracking)
    )
