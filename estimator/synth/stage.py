"""The synthetic stage: runway geometry, the default camera rig and the cluttered room.

Default rig (paper 6.2): the runway is x in [0, width], z in [0, length]; three camera
pairs, one camera on each side of the stage per pair, both standing behind their area and
looking diagonally into it so that their rays to the performer cross at a wide angle.
Pair k covers area k, the k-th third of the runway. With `facing_pairs`, each area is also
watched by a second pair standing ahead of it and looking back, so that four cameras see
the performer from the front and the back diagonals (the arrangement of the paper's
four-camera experiments, section 5 and Fig. 4; the show's own rig is the pairs alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from estimator.camera import Area, Camera, CameraSet, look_at


@dataclass(frozen=True)
class StageSpec:
    """Runway size and camera rig.

    Attributes:
        width_m, length_m: the runway, x in [0, width], z in [0, length].
        pairs: which of the `num_pairs` camera pairs to build (indices).
        num_pairs: areas along the runway, one camera pair each.
        side_offset_m: distance of the cameras from the runway edge.
        back_offset_m: how far behind its area's centre a pair stands.
        camera_height_m: camera centre height.
        hfov_deg: horizontal field of view.
        image_size: (width, height) pixels.
        fps: frames per second.
        facing_pairs: also a pair ahead of each area looking back at it; the area's
            cameras are then the four (named cam{2 num_pairs + 2k} and cam{2 num_pairs
            + 2k + 1} for area k).
    """

    width_m: float = 3.0
    length_m: float = 10.0
    pairs: tuple[int, ...] = (0, 1, 2)
    num_pairs: int = 3
    side_offset_m: float = 2.5
    back_offset_m: float = 2.2
    camera_height_m: float = 2.0
    hfov_deg: float = 64.0
    image_size: tuple[int, int] = (640, 480)
    fps: float = 100.0
    facing_pairs: bool = False

    def __post_init__(self) -> None:
        if self.width_m <= 0 or self.length_m <= 0:
            raise ValueError("stage width_m and length_m must be > 0")
        if not self.pairs or any(not 0 <= p < self.num_pairs for p in self.pairs):
            raise ValueError(f"pairs must be indices in [0, {self.num_pairs}), got {self.pairs}")
        if not 10 < self.hfov_deg < 150:
            raise ValueError(f"hfov_deg must be in (10, 150), got {self.hfov_deg}")


def build_rig(spec: StageSpec) -> CameraSet:
    """Cameras cam{2k} (left, x < 0) and cam{2k+1} (right, x > width) for each pair k (and
    the facing pairs), and the areas assigned to them. Zero lens distortion (the renderer
    is a pinhole)."""
    w, h = spec.image_size
    fx = (w / 2) / np.tan(np.radians(spec.hfov_deg) / 2)
    K = np.array([[fx, 0, w / 2], [0, fx, h / 2], [0, 0, 1.0]])
    area_len = spec.length_m / spec.num_pairs
    cams: list[Camera] = []
    facing: list[Camera] = []
    areas: list[Area] = []
    for k in spec.pairs:
        zc = (k + 0.5) * area_len
        # (first camera number, where the pair stands along z, where it looks along z)
        rows = [(2 * k, zc - spec.back_offset_m, zc + 0.2)]
        if spec.facing_pairs:
            rows.append((2 * spec.num_pairs + 2 * k, zc + spec.back_offset_m, zc - 0.2))
        names = []
        for j, (first, z_cam, z_look) in enumerate(rows):
            target = np.array([spec.width_m / 2, 0.9, z_look])
            for side, x in (("left", -spec.side_offset_m), ("right", spec.width_m + spec.side_offset_m)):
                name = f"cam{first + (side == 'right')}"
                R, t = look_at(np.array([x, spec.camera_height_m, z_cam]), target)
                (cams if j == 0 else facing).append(Camera(name, (w, h), spec.fps, K.copy(), np.zeros(5), R, t))
                names.append(name)
        areas.append(Area(f"area{k}", tuple(names), (0.0, spec.width_m), (k * area_len, (k + 1) * area_len)))
    return CameraSet(tuple(cams + facing), tuple(areas))


def room_boxes(spec: StageSpec, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Clutter around the stage: (extents (3,), centre (3,), rgb (3,) in [0, 1]) boxes,
    placed beyond the cameras so they never stand between a camera and the runway."""
    boxes = []
    x_sides = (-spec.side_offset_m - 1.5, spec.width_m + spec.side_offset_m + 1.5)
    for xs in x_sides:
        for _ in range(14):
            ext = rng.uniform([0.3, 0.3, 0.3], [1.2, 2.2, 1.2])
            cz = rng.uniform(-3.0, spec.length_m + 3.0)
            cx = xs + np.sign(xs - spec.width_m / 2) * rng.uniform(0.0, 1.5)
            boxes.append((ext, np.array([cx, ext[1] / 2, cz]), rng.uniform(0.3, 0.9, 3)))
    for zs in (-4.0, spec.length_m + 4.0):
        for _ in range(6):
            ext = rng.uniform([0.4, 0.4, 0.3], [1.5, 2.5, 1.0])
            cx = rng.uniform(-spec.side_offset_m - 3, spec.width_m + spec.side_offset_m + 3)
            boxes.append((ext, np.array([cx, ext[1] / 2, zs]), rng.uniform(0.3, 0.9, 3)))
    return boxes


def floor_texture(
    spec: StageSpec, rng: np.random.Generator, px_per_m: int = 64
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """An RGB uint8 texture of the floor (planks off the runway, a lighter runway with
    fine grain) and its extent (x0, x1, z0, z1) in metres."""
    x0, x1 = -spec.side_offset_m - 4.0, spec.width_m + spec.side_offset_m + 4.0
    z0, z1 = -5.0, spec.length_m + 5.0
    W, H = int((x1 - x0) * px_per_m), int((z1 - z0) * px_per_m)
    xs = np.linspace(x0, x1, W)
    zs = np.linspace(z0, z1, H)
    X, Z = np.meshgrid(xs, zs)
    plank = np.floor(X / 0.25)
    # A mid-grey plank floor around a light runway.
    tone = 0.6 + 0.1 * np.sin(plank * 12.9898) ** 2 + 0.03 * np.sin(Z * 9.0 + plank)
    runway = (X >= 0) & (spec.width_m >= X) & (Z >= 0) & (spec.length_m >= Z)
    # The runway: a light floor with a visible grain (what lets shadows be told from objects).
    grain = np.asarray(cv2.GaussianBlur(rng.normal(0, 1.0, tone.shape).astype(np.float32), (0, 0), 1.2))
    grain = grain / (grain.std() + 1e-9)
    tone = np.where(runway, 0.74 + 0.03 * np.sin(Z * 3.1) + 0.06 * grain, tone)
    tone = tone + rng.normal(0, 0.02, tone.shape)
    rgb = np.stack([tone * 1.0, tone * 0.86, tone * 0.7], axis=-1)
    edge = runway & ((np.abs(X) < 0.03) | (np.abs(X - spec.width_m) < 0.03))
    rgb[edge] = 0.9
    return (np.clip(rgb, 0, 1) * 255).astype(np.uint8), (x0, x1, z0, z1)
