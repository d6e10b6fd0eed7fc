"""Calibrated cameras: the camera-set file, projection with OpenCV distortion, rays, areas.

Convention: OpenCV pinhole, x_cam = R @ X_world + t, +Z forward, +Y down in the image.
World: metres, Y up, the floor is the XZ plane. The JSON layout is in docs/formats.md.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from estimator.fileformat import describe_validation_error
from estimator.numbers import Finite, FinitePositive, Integer
from estimator.skeleton import check_shape

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ file schema (pydantic)

Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Row3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]


class CameraModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    name: str = Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f]+$")
    image_size: Annotated[list[Annotated[Integer, Field(le=16384)]], Field(min_length=2, max_length=2)]
    fps: FinitePositive = Field(ge=1, le=1000, description="frames per second, 1 to 1000")
    K: Annotated[list[Row3], Field(min_length=3, max_length=3)]
    dist: Annotated[list[Finite], Field(min_length=4, max_length=14)] = Field(default_factory=lambda: [0.0] * 5)
    R: Annotated[list[Row3], Field(min_length=3, max_length=3)]
    t: Vec3
    node: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_.:-]+$",
        description="the machine the camera is wired to, for a show spread over machines "
        "(a Ray resource that machine's node was started with); absent: anywhere",
    )

    @field_validator("image_size")
    @classmethod
    def _positive_size(cls, v: list[int]) -> list[int]:
        if min(v) <= 0:
            raise ValueError(f"image_size must be [width, height] > 0, got {v}")
        return v

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, v: list[list[float]]) -> list[list[float]]:
        K = np.array(v)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9 or np.any(K[1, 0:1]) or np.any(K[2, :2]):
            raise ValueError("K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        return v

    @field_validator("R")
    @classmethod
    def _rotation(cls, v: list[list[float]]) -> list[list[float]]:
        R = np.array(v)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("R must be a rotation matrix (orthonormal, determinant +1)")
        return v


#: A floor coordinate (metres): a finite number, not a boolean or a string, within a
#: kilometre of the origin (a stage, not a typo).
StageMetres = Annotated[Finite, Field(ge=-1000.0, le=1000.0)]


class AreaModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    name: str = Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f\x7f]+$")
    cameras: Annotated[list[str], Field(min_length=2)]
    x_range: Annotated[list[StageMetres], Field(min_length=2, max_length=2)]
    z_range: Annotated[list[StageMetres], Field(min_length=2, max_length=2)]

    @field_validator("x_range", "z_range")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if not v[0] < v[1]:
            raise ValueError(f"range must be [low, high] with low < high, got {v}")
        return v


class CameraSetModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    units: str = "m"
    up: str = "y"
    cameras: Annotated[list[CameraModel], Field(min_length=1)]
    areas: list[AreaModel] = Field(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> CameraSetModel:
        if self.units != "m":
            raise ValueError(f"units must be 'm' (metres), got {self.units!r}")
        if self.up != "y":
            raise ValueError(f"up must be 'y', got {self.up!r}")
        names = [c.name for c in self.cameras]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"camera names must be unique; repeated: {sorted(dup)}")
        for i, a in enumerate(self.areas):
            for c in a.cameras:
                if c not in names:
                    raise ValueError(f"areas[{i}] ({a.name!r}) uses camera {c!r}, not among cameras {names}")
            if len(set(a.cameras)) != len(a.cameras):
                raise ValueError(f"areas[{i}] ({a.name!r}) lists a camera twice: {a.cameras}")
        return self


class CameraSetError(ValueError):
    """A camera-set file that is not valid; the message names the file and field."""


# ------------------------------------------------------------------ runtime objects


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    Attributes:
        name: unique name.
        size_wh: (width, height) pixels.
        fps: frames per second.
        K: (3, 3) float64 intrinsics, pixels.
        dist: (N,) float64 OpenCV distortion coefficients k1 k2 p1 p2 [k3 ...].
        R: (3, 3) float64 world-to-camera rotation.
        t: (3,) float64 metres, world-to-camera translation.
        node: the machine the camera is wired to (a Ray resource of its node, app/cluster/),
            or None: any machine.
    """

    name: str
    size_wh: tuple[int, int]
    fps: float
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    node: str | None = None

    def __post_init__(self) -> None:
        for attr, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
            arr = np.asarray(getattr(self, attr), dtype=np.float64)
            check_shape(f"Camera.{attr}", arr, shape)
            object.__setattr__(self, attr, arr)
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=np.float64).ravel())

    @cached_property
    def center_world(self) -> np.ndarray:
        """(3,) metres: the optical centre O_c in the world frame (read-only)."""
        c = -self.R.T @ self.t
        c.flags.writeable = False
        return c

    @cached_property
    def _rvec(self) -> np.ndarray:
        """R as an OpenCV rotation vector (once: `project` runs several times a frame)."""
        rvec, _ = cv2.Rodrigues(self.R)
        return rvec

    @property
    def T_cam_world(self) -> np.ndarray:
        """(4, 4) world-to-camera transform."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points to (N, 3) camera-frame points, metres."""
        return np.asarray(points_world, dtype=np.float64) @ self.R.T + self.t

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates of world points, with lens distortion.

        Args:
            points_world: (N, 3) float64 metres, world frame.

        Returns:
            (N, 2) float64 pixels (x right, y down); NaN for points behind the camera.
        """
        P = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        if P.shape[0] == 0:
            return np.zeros((0, 2))
        px, _ = cv2.projectPoints(P, self._rvec, self.t, self.K, self.dist)
        px = px.reshape(-1, 2)
        px[self.to_camera(P)[:, 2] <= 0] = np.nan
        return px

    def backproject(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays through pixels.

        Args:
            pixels: (N, 2) float64 pixel coordinates (distorted, as seen in the image).

        Returns:
            origin (3,) metres (the camera centre) and directions (N, 3) unit vectors, world.
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        norm = cv2.undistortPoints(px, self.K, self.dist, criteria=criteria).reshape(-1, 2)
        d_cam = np.concatenate([norm, np.ones((norm.shape[0], 1))], axis=1)
        d_world = d_cam @ self.R  # R^T @ d for each row
        d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
        return self.center_world, d_world


@dataclass(frozen=True)
class Area:
    """A floor region covered by a pair of cameras (paper section 3), or by more: position
    and posture then use all of them."""

    name: str
    cameras: tuple[str, ...]
    x_range: tuple[float, float]
    z_range: tuple[float, float]

    def contains(self, x: float, z: float) -> bool:
        return self.x_range[0] <= x <= self.x_range[1] and self.z_range[0] <= z <= self.z_range[1]


@dataclass(frozen=True)
class CameraSet:
    """All cameras of a stage and the areas assigned to camera pairs."""

    cameras: tuple[Camera, ...]
    areas: tuple[Area, ...] = ()

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        for a in self.areas:
            for c in a.cameras:
                if c not in names:
                    raise ValueError(f"area {a.name!r} uses unknown camera {c!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"no camera {name!r} in the set (cameras: {', '.join(self.names)})")

    def area_at(self, x: float, z: float) -> Area | None:
        """The first area containing floor point (x, z), or None."""
        return next((a for a in self.areas if a.contains(x, z)), None)

    def subset(self, names: list[str]) -> CameraSet:
        """Only the named cameras, and the areas whose two cameras are both kept."""
        cams = tuple(self.camera(n) for n in names)
        areas = tuple(a for a in self.areas if set(a.cameras) <= set(names))
        return CameraSet(cams, areas)

    # -- file I/O
    def to_dict(self) -> dict:
        return {
            "units": "m",
            "up": "y",
            "cameras": [
                {
                    "name": c.name,
                    "image_size": list(c.size_wh),
                    "fps": c.fps,
                    "K": c.K.tolist(),
                    "dist": c.dist.tolist(),
                    "R": c.R.tolist(),
                    "t": c.t.tolist(),
                }
                | ({} if c.node is None else {"node": c.node})
                for c in self.cameras
            ],
            "areas": [
                {
                    "name": a.name,
                    "cameras": list(a.cameras),
                    "x_range": list(a.x_range),
                    "z_range": list(a.z_range),
                }
                for a in self.areas
            ],
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @staticmethod
    def from_dict(data: object, where: str = "camera set") -> CameraSet:
        """Validate and convert; CameraSetError names each bad field (e.g. cameras.0.K)."""
        try:
            m = CameraSetModel.model_validate(data)
        except ValidationError as exc:
            raise CameraSetError(describe_validation_error(where, "camera set", exc)) from None
        cams = tuple(
            Camera(
                c.name,
                (c.image_size[0], c.image_size[1]),
                c.fps,
                np.array(c.K),
                np.array(c.dist),
                np.array(c.R),
                np.array(c.t),
                c.node,
            )
            for c in m.cameras
        )
        areas = tuple(
            Area(
                a.name,
                tuple(a.cameras),
                (a.x_range[0], a.x_range[1]),
                (a.z_range[0], a.z_range[1]),
            )
            for a in m.areas
        )
        return CameraSet(cams, areas)

    @staticmethod
    def load(path: str | Path) -> CameraSet:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"camera set file {path} does not exist")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise CameraSetError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
        return CameraSet.from_dict(data, where=str(path))


def look_at(
    center_world: np.ndarray, target_world: np.ndarray, up_world: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """R, t of a camera at `center_world` looking at `target_world`, image up ~ world +Y."""
    up = np.array([0.0, 1.0, 0.0]) if up_world is None else np.asarray(up_world, dtype=np.float64)
    c = np.asarray(center_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # image right (+x) with image down = +y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c
