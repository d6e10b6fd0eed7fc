"""Rendering synthetic multi-camera footage of the body on the stage (pyrender).

Each camera's empty-stage image (floor texture, clutter, shading) is rendered once. Per
frame, the full-resolution body is skinned and rendered with pyrender (OSMesa, or EGL where
PYOPENGL_PLATFORM=egl), then composited over the background with a planar cast shadow,
which darkens the floor by a constant ratio, as a real shadow does. Sensor noise, gain
flicker and optional motion blur follow; frames come out grey, as in the paper.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.body import Body, skin
from estimator.camera import Camera, CameraSet
from estimator.synth.stage import StageSpec, floor_texture, room_boxes

log = logging.getLogger(__name__)

#: Bumped whenever the look of rendered footage changes, so that cached footage is redone.
RENDER_VERSION = 2


@dataclass(frozen=True)
class Realism:
    """What makes footage hard; each can be switched off.

    Attributes:
        texture: patterned tight clothing on the body (gives corners to track).
        clutter: boxes around the stage and a textured floor; else a uniform grey room.
        shading: directional light; else flat ambient light.
        shadows: planar cast shadow of the body on the floor.
        shadow_ratio: floor brightness inside the shadow relative to outside.
        noise_sigma: grey levels, Gaussian sensor noise.
        flicker: relative amplitude of the frame-to-frame gain change.
        motion_blur_subframes: 0 or 1 off; n >= 2 averages n renders over the exposure.
        exposure_s: exposure time for motion blur.
        light_dir: direction the light travels (world), normalised.
    """

    texture: bool = True
    clutter: bool = True
    shading: bool = True
    shadows: bool = True
    shadow_ratio: float = 0.6
    noise_sigma: float = 2.0
    flicker: float = 0.02
    motion_blur_subframes: int = 0
    exposure_s: float = 0.008
    light_dir: tuple[float, float, float] = (0.35, -1.0, 0.25)

    def __post_init__(self) -> None:
        if not 0.0 < self.shadow_ratio <= 1.0:
            raise ValueError(f"shadow_ratio must be in (0, 1], got {self.shadow_ratio}")
        if self.noise_sigma < 0 or self.flicker < 0:
            raise ValueError("noise_sigma and flicker must be >= 0")
        if self.light_dir[1] >= 0:
            raise ValueError(f"light_dir must point down (negative y), got {self.light_dir}")
        if self.motion_blur_subframes < 0:
            raise ValueError("motion_blur_subframes must be >= 0")


@dataclass(frozen=True)
class RenderedFrame:
    """One frame set: grey images (H, W) uint8 and body masks (H, W) bool per camera."""

    images: tuple[np.ndarray, ...]
    masks: tuple[np.ndarray, ...]


def clothing_colors(body: Body, textured: bool = True) -> np.ndarray:
    """(V, 3) float RGB in [0, 1] for the full mesh: skin on head and hands, a tight suit
    with a blocky pattern elsewhere (cells of 6 cm in the rest posture)."""
    names = body.skeleton.names
    w = body.full.weights
    skin_joints = [
        names.index(n) for n in names if n in ("Head", "Neck1") or "Hand" in n or "Thumb" in n or "Finger" in n
    ]
    skin_w = w[:, skin_joints].sum(axis=1)
    suit = np.array([0.05, 0.055, 0.09])  # a dark suit: it stands out on the light runway and the grey room
    if textured:
        cell = np.floor(body.full.vertices / 0.06)
        h = np.abs(np.sin(cell @ np.array([12.9898, 78.233, 37.719])) * 43758.5453) % 1.0
        stripe = (np.floor(body.full.vertices[:, 1] / 0.15) % 2) * 0.15
        tone = 0.45 + 0.55 * h[:, None] - stripe[:, None]
        suit_rgb = np.clip(suit[None] * 1.6 * tone, 0, 1)
    else:
        suit_rgb = np.broadcast_to(suit, (w.shape[0], 3))
    skin_rgb = np.array([0.85, 0.66, 0.55])
    return np.where(skin_w[:, None] > 0.5, skin_rgb[None], suit_rgb)


def _gl_pose(cam: Camera) -> np.ndarray:
    """pyrender camera pose (camera-to-world, OpenGL axes: -Z forward, +Y up)."""
    pose = np.eye(4)
    pose[:3, :3] = cam.R.T @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = cam.center_world
    return pose


class SyntheticStage:
    """Renders frame sets of `body` seen by `cameras` on the stage.

    Not thread-safe: it owns an OpenGL context.
    """

    def __init__(self, body: Body, cameras: CameraSet, stage: StageSpec, realism: Realism, seed: int = 0) -> None:
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        import pyrender
        import trimesh

        self._pyrender = pyrender
        self._trimesh = trimesh
        self.body = body
        self.cameras = cameras
        self.stage = stage
        self.realism = realism
        self.seed = seed
        sizes = {c.size_wh for c in cameras.cameras}
        if len(sizes) != 1:
            raise ValueError(f"all cameras must share one image size to render, got {sorted(sizes)}")
        self.size_wh = sizes.pop()
        self._renderer = pyrender.OffscreenRenderer(*self.size_wh)
        self._colors = (clothing_colors(body, realism.texture) * 255).astype(np.uint8)
        light = np.asarray(realism.light_dir, dtype=np.float64)
        self._light_dir = light / np.linalg.norm(light)
        self._backgrounds = [self._render_background(c) for c in cameras.cameras]
        self._body_scene, self._cam_nodes = self._make_body_scene()
        self._body_node = None

    # ---------------------------------------------------------------- scenes
    def _light_pose(self) -> np.ndarray:
        # pyrender lights shine along their local -Z.
        z = -self._light_dir
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        return pose

    def _lights(self, scene) -> None:
        pr = self._pyrender
        if self.realism.shading:
            scene.add(pr.DirectionalLight(color=np.ones(3), intensity=2.5), pose=self._light_pose())

    def _camera(self, cam: Camera):
        K = cam.K
        return self._pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=0.05, zfar=100.0)

    def _render_background(self, cam: Camera) -> np.ndarray:
        pr, tm = self._pyrender, self._trimesh
        amb = 0.6 if self.realism.shading else 1.0
        scene = pr.Scene(bg_color=[0.7, 0.7, 0.72, 1.0], ambient_light=[amb] * 3)
        rng = np.random.default_rng(self.seed + 1000)
        if self.realism.clutter:
            tex, (x0, x1, z0, z1) = floor_texture(self.stage, rng)
            verts = np.array([[x0, 0, z0], [x1, 0, z0], [x1, 0, z1], [x0, 0, z1]], dtype=np.float64)
            uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
            from PIL import Image

            floor = tm.Trimesh(verts, [[0, 2, 1], [0, 3, 2]], process=False)
            floor.visual = tm.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
            scene.add(pr.Mesh.from_trimesh(floor))
            for ext, center, rgb in room_boxes(self.stage, rng):
                box = tm.creation.box(extents=ext)
                box.apply_translation(center)
                box.visual.face_colors = np.append((rgb * 255).astype(np.uint8), 255)
                scene.add(pr.Mesh.from_trimesh(box, smooth=False))
        else:
            floor = tm.creation.box(extents=[40, 0.01, 40])
            floor.apply_translation([0, -0.005, 0])
            floor.visual.face_colors = [150, 150, 150, 255]
            scene.add(pr.Mesh.from_trimesh(floor, smooth=False))
        self._lights(scene)
        scene.add(self._camera(cam), pose=_gl_pose(cam))
        color, _ = self._renderer.render(scene)
        return color.astype(np.float32)

    def _make_body_scene(self):
        pr = self._pyrender
        amb = 0.35 if self.realism.shading else 1.0
        scene = pr.Scene(bg_color=[0, 0, 0, 0], ambient_light=[amb] * 3)
        self._lights(scene)
        nodes = [scene.add(self._camera(c), pose=_gl_pose(c)) for c in self.cameras.cameras]
        return scene, nodes

    # ---------------------------------------------------------------- frames
    def _body_layers(self, vertices: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per camera: body colour (H, W, 3) float32 and mask (H, W) bool for one posture."""
        pr, tm = self._pyrender, self._trimesh
        mesh = tm.Trimesh(vertices, self.body.full.faces, vertex_colors=self._colors, process=False)
        if self._body_node is not None:
            self._body_scene.remove_node(self._body_node)
        self._body_node = self._body_scene.add(pr.Mesh.from_trimesh(mesh, smooth=True))
        out = []
        for node in self._cam_nodes:
            self._body_scene.main_camera_node = node
            color, depth = self._renderer.render(self._body_scene)
            out.append((color.astype(np.float32), depth > 0))
        return out

    def _shadow_masks(self, match_vertices: np.ndarray) -> list[np.ndarray]:
        """Per camera (H, W) float32 in [0, 1]: the body's planar shadow on the floor."""
        d = self._light_dir
        v = match_vertices
        on_floor = v - d[None] * (v[:, 1:2] / d[1])
        on_floor[:, 1] = 0.0
        W, H = self.size_wh
        masks = []
        for cam in self.cameras.cameras:
            px = cam.project(on_floor)
            ok = np.isfinite(px).all(axis=1)
            tris = px[self.body.match.faces]
            good = ok[self.body.match.faces].all(axis=1)
            m = np.zeros((H, W), np.uint8)
            if good.any():
                cv2.fillPoly(m, list(np.round(tris[good] * 4).astype(np.int32)), 255, lineType=cv2.LINE_8, shift=2)
            masks.append(cv2.GaussianBlur(m, (5, 5), 1.5).astype(np.float32) / 255.0)
        return masks

    def render(self, local_rotations: np.ndarray, root_positions: np.ndarray, frame_index: int) -> RenderedFrame:
        """Render one frame set.

        Args:
            local_rotations: (S, J, 3, 3) float64, S >= 1 sub-frame postures over the
                exposure (S = 1 without motion blur).
            root_positions: (S, 3) float64 metres, world.
            frame_index: seeds this frame's noise and flicker.
        """
        S = local_rotations.shape[0]
        verts = skin(self.body.full, self.body.skeleton, local_rotations, root_positions)
        acc: list[np.ndarray] = []
        masks: list[np.ndarray] = []
        shadow_src = skin(
            self.body.match,
            self.body.skeleton,
            local_rotations[S // 2 : S // 2 + 1],
            root_positions[S // 2 : S // 2 + 1],
        )[0]
        shadows = self._shadow_masks(shadow_src) if self.realism.shadows else None
        for s in range(S):
            layers = self._body_layers(verts[s])
            for c, (rgb, mask) in enumerate(layers):
                bg = self._backgrounds[c]
                if shadows is not None:
                    bg = bg * (1.0 - (1.0 - self.realism.shadow_ratio) * shadows[c][..., None])
                comp = np.where(mask[..., None], rgb, bg)
                if s == 0:
                    acc.append(comp / S)
                    masks.append(mask.copy())
                else:
                    acc[c] += comp / S
                    masks[c] |= mask
        rng = np.random.default_rng([self.seed, frame_index])
        return RenderedFrame(tuple(self._sensor(a, rng) for a in acc), tuple(masks))

    def render_empty(self, frame_index: int) -> tuple[np.ndarray, ...]:
        """Grey images of the empty stage (the background clip)."""
        rng = np.random.default_rng([self.seed, 1_000_000 + frame_index])
        return tuple(self._sensor(bg.copy(), rng) for bg in self._backgrounds)

    def _sensor(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        gain = 1.0 + self.realism.flicker * rng.uniform(-1.0, 1.0)
        grey = grey * gain
        if self.realism.noise_sigma > 0:
            grey = grey + rng.normal(0.0, self.realism.noise_sigma, grey.shape).astype(np.float32)
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)

    def close(self) -> None:
        self._renderer.delete()
