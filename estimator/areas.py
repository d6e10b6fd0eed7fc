"""Checks of camera areas against the cameras: does each area's camera pair see all of it,
and do the areas together cover the stage."""

from __future__ import annotations

import numpy as np

from estimator.camera import Area, CameraSet

BODY_CENTRE_M = 0.9  # the tracked target's height (the plane H)
GRID = 9  # samples per side of an area or the stage


def _grid(x_range: tuple[float, float], z_range: tuple[float, float], n: int = GRID) -> np.ndarray:
    xs, zs = np.meshgrid(np.linspace(*x_range, n), np.linspace(*z_range, n))
    return np.stack([xs.ravel(), zs.ravel()], axis=1)


def unseen_fraction(cameras: CameraSet, area: Area, height_m: float = BODY_CENTRE_M) -> dict[str, float]:
    """Camera name -> fraction of the area's sample points (at `height_m`) outside its image."""
    pts = _grid(area.x_range, area.z_range)
    world = np.stack([pts[:, 0], np.full(len(pts), height_m), pts[:, 1]], axis=1)
    out = {}
    for name in area.cameras:
        cam = cameras.camera(name)
        px = cam.project(world)
        W, H = cam.size_wh
        inside = np.isfinite(px).all(axis=1) & (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
        out[name] = float(1.0 - inside.mean())
    return out


def area_problems(
    cameras: CameraSet, stage: tuple[tuple[float, float], tuple[float, float]] | None = None
) -> list[str]:
    """What is wrong with the areas, in words; empty when none. stage: (x_range, z_range)
    metres that the areas must cover (default: their bounding box)."""
    problems = []
    if not cameras.areas:
        return ["no areas: draw at least one and give it a camera pair"]
    for area in cameras.areas:
        for name, frac in unseen_fraction(cameras, area).items():
            if frac > 0:
                problems.append(
                    f"area {area.name}: camera {name} does not see {frac:.0%} of it at the body-centre height "
                    f"({BODY_CENTRE_M} m); shrink or move the area, or assign another camera"
                )
    if stage is None:
        xs = [v for a in cameras.areas for v in a.x_range]
        zs = [v for a in cameras.areas for v in a.z_range]
        stage = ((min(xs), max(xs)), (min(zs), max(zs)))
    pts = _grid(stage[0], stage[1], 2 * GRID)
    covered = np.zeros(len(pts), dtype=bool)
    for a in cameras.areas:
        covered |= (
            (pts[:, 0] >= a.x_range[0] - 1e-9)
            & (pts[:, 0] <= a.x_range[1] + 1e-9)
            & (pts[:, 1] >= a.z_range[0] - 1e-9)
            & (pts[:, 1] <= a.z_range[1] + 1e-9)
        )
    if not covered.all():
        gap = pts[~covered][0]
        problems.append(
            f"the areas leave {1 - covered.mean():.0%} of the stage x {list(stage[0])}, z {list(stage[1])} m "
            f"uncovered, e.g. at x {gap[0]:.2f}, z {gap[1]:.2f} m"
        )
    return problems
