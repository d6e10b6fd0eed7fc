"""Global position on the plane H (paper section 3, eq. 2) and camera-area selection.

Each camera's ray through its target position is projected onto the plane H (height h_b,
parallel to the floor): a line in XZ through the camera centre. The body centre G is the
intersection of the lines of the area's camera pair (least squares for more lines, or
when numerical error makes them miss).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from estimator.camera import Area, CameraSet
from estimator.skeleton import check_shape

log = logging.getLogger(__name__)


def intersect_on_plane(origins: np.ndarray, directions: np.ndarray, hb: float) -> np.ndarray:
    """Least-squares intersection of rays projected onto the plane y = hb.

    Args:
        origins: (N, 3) float64 metres, ray origins (camera centres), world.
        directions: (N, 3) float64 ray directions, world.
        hb: metres, height of the plane H.

    Returns:
        (3,) float64 metres: G = (x, hb, z).

    Raises:
        ValueError: fewer than two rays, or their ground tracks are (nearly) parallel.
    """
    origin = np.asarray(origins, dtype=np.float64)
    direction = np.asarray(directions, dtype=np.float64)
    check_shape("origins", origin, (None, 3))
    check_shape("directions", direction, (origin.shape[0], 3))
    if origin.shape[0] < 2:
        raise ValueError(f"need at least two rays to intersect, got {origin.shape[0]}")
    # Minimise sum_c |(I - u u^T)(p - o_c)|^2 over p in XZ: a 2x2 system, solved in
    # closed form (numpy's calls on 2x2 arrays cost more than the arithmetic; this runs
    # twice a frame).
    a00 = a01 = a11 = b0 = b1 = 0.0
    for (ox, _, oz), (dx, _, dz) in zip(origin.tolist(), direction.tolist(), strict=True):
        norm = math.hypot(dx, dz)
        if not (math.isfinite(norm) and math.isfinite(ox) and math.isfinite(oz)):
            raise ValueError("a ray is not finite (a target pixel outside what the camera model can undistort)")
        if norm < 1e-9:
            raise ValueError("a ray is vertical: its projection onto H is a point, not a line")
        ux, uz = dx / norm, dz / norm
        p00, p01, p11 = 1.0 - ux * ux, -ux * uz, 1.0 - uz * uz
        a00, a01, a11 = a00 + p00, a01 + p01, a11 + p11
        b0 += p00 * ox + p01 * oz
        b1 += p01 * ox + p11 * oz
    half_trace = 0.5 * (a00 + a11)
    spread = math.hypot(0.5 * (a00 - a11), a01)
    if half_trace - spread <= (half_trace + spread) * 1e-8:  # condition number over 1e8
        raise ValueError("the projected lines are parallel: the cameras see the target along one line")
    det = a00 * a11 - a01 * a01
    return np.array([(a11 * b0 - a01 * b1) / det, hb, (a00 * b1 - a01 * b0) / det])


def position_from_pixels(cameras: CameraSet, names: list[str], pixels: np.ndarray, hb: float) -> np.ndarray:
    """G (3,) metres from target pixels (N, 2) of the named cameras (paper eq. 2)."""
    origins, dirs = [], []
    for name, px in zip(names, np.asarray(pixels, dtype=np.float64).reshape(-1, 2), strict=True):
        o, d = cameras.camera(name).backproject(px[None])
        origins.append(o)
        dirs.append(d[0])
    return intersect_on_plane(np.array(origins), np.array(dirs), hb)


def tracking_cameras(area: Area, usable: set[str]) -> list[str]:
    """The area's cameras that are tracking, in the area's order."""
    return [n for n in area.cameras if n in usable]


@dataclass
class AreaSelector:
    """Chooses the camera pair for the current position, with hysteresis, and hands over
    between pairs without a jump: the difference between the new pair's and the old pair's
    estimate at the switch is carried and decays over `blend_s`.

    Attributes:
        cameras: the set with its areas.
        margin_m: how far inside another area the position must be before switching.
        blend_s: seconds over which a hand-over offset decays.
    """

    cameras: CameraSet
    margin_m: float = 0.2
    blend_s: float = 0.3

    def __post_init__(self) -> None:
        if not self.cameras.areas:
            raise ValueError("the camera set defines no areas: add areas assigning camera pairs to the floor")
        self.reset()

    def reset(self) -> None:
        self.current: Area | None = None
        self._offset = np.zeros(3)
        self._offset_left_s = 0.0

    def choose(self, position: np.ndarray | None, usable: set[str]) -> Area | None:
        """The area to use next, given the last position (None before the first) and the
        cameras that are tracking: an area is usable while at least two of its cameras
        track (all of a pair; two or more of a four-camera area)."""
        candidates = [a for a in self.cameras.areas if len(tracking_cameras(a, usable)) >= 2]
        if not candidates:
            return None
        if position is None:
            return candidates[0] if self.current not in candidates else self.current
        x, z = float(position[0]), float(position[2])
        if self.current in candidates and self.current is not None:
            a = self.current
            inside = (a.x_range[0] - self.margin_m <= x <= a.x_range[1] + self.margin_m) and (
                a.z_range[0] - self.margin_m <= z <= a.z_range[1] + self.margin_m
            )
            if inside:
                return a
        containing = [a for a in candidates if a.contains(x, z)]
        if containing:
            return containing[0]

        def dist(a: Area) -> float:
            dx = max(a.x_range[0] - x, 0.0, x - a.x_range[1])
            dz = max(a.z_range[0] - z, 0.0, z - a.z_range[1])
            return float(np.hypot(dx, dz))

        return min(candidates, key=dist)

    def smooth(self, area: Area, g_new_pair: np.ndarray, g_old_pair: np.ndarray | None, dt: float) -> np.ndarray:
        """Apply hand-over blending; `g_old_pair` is the old pair's estimate on the frame of
        a switch (None otherwise)."""
        if area is not self.current:
            if self.current is not None and g_old_pair is not None:
                self._offset = g_old_pair - g_new_pair + self._offset
                self._offset_left_s = self.blend_s
            log.info("camera area %s -> %s", getattr(self.current, "name", None), area.name)
            self.current = area
        out = g_new_pair + self._offset
        # Linear decay to zero over blend_s.
        if self._offset_left_s > 0:
            step = min(dt, self._offset_left_s)
            self._offset *= 1.0 - step / self._offset_left_s
            self._offset_left_s -= step
        return out
