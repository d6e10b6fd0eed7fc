"""The 3D view (viser on a loopback port; browsers reach it through the console's /viewer/):
stage floor and camera areas, camera frustums with their live images, the estimated pose as a
skinned body (translucent blue), the smoothed CG playback as a second skinned body (the
"costume", solid rose) and the position trail.

Updates come from the show's pipeline thread (`update`), throttled: bones at `pose_hz`,
camera images and the trail at `image_hz`, so a browser on a phone keeps up.
"""

from __future__ import annotations

import collections
import logging
import time
from typing import Any

import cv2
import numpy as np

from app.console.show import ShowFrame
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz, quat_wxyz_from_matrix

log = logging.getLogger(__name__)

ESTIMATE_COLOUR = (70, 150, 255)
COSTUME_COLOUR = (230, 90, 140)


def _floor_box(cameras: CameraSet) -> tuple[float, float, float, float]:
    """x0, x1, z0, z1 metres: the areas' extent (the stage), or 10 m x 3 m around the origin."""
    if not cameras.areas:
        return -5.0, 5.0, -1.5, 1.5
    xs = [v for a in cameras.areas for v in a.x_range]
    zs = [v for a in cameras.areas for v in a.z_range]
    return min(xs), max(xs), min(zs), max(zs)


def _rect_segments(x0: float, x1: float, z0: float, z1: float, y: float) -> np.ndarray:
    c = np.array([[x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)  # (4, 2, 3)


class StageView:
    """A viser server showing one stage; `set_body` binds the two skinned bodies."""

    def __init__(self, host: str, port: int, pose_hz: float = 25.0, image_hz: float = 4.0) -> None:
        import viser

        self.server: Any = viser.ViserServer(host=host, port=port, label="Virtual fashion show", verbose=False)
        self.server.scene.set_up_direction("+y")
        self.port = int(self.server.get_port())
        self.pose_period = 1.0 / pose_hz
        self.image_period = 1.0 / image_hz
        self._last_pose = self._last_image = 0.0
        self._frustums: dict[str, Any] = {}
        self._bodies: dict[str, Any] = {}
        self._body: Body | None = None
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=400)
        self._cameras: CameraSet | None = None

    def stop(self) -> None:
        self.server.stop()

    def set_stage(self, cameras: CameraSet) -> None:
        """Floor, areas and camera frustums of a camera set."""
        scene = self.server.scene
        self._cameras = cameras
        x0, x1, z0, z1 = _floor_box(cameras)
        scene.add_grid(
            "/stage/floor",
            width=x1 - x0 + 2.0,
            height=z1 - z0 + 2.0,
            plane="xz",
            position=((x0 + x1) / 2, 0.0, (z0 + z1) / 2),
            cell_size=0.5,
            section_size=1.0,
        )
        for i, area in enumerate(cameras.areas):
            colour = np.array([(60, 180, 90), (200, 150, 40), (90, 120, 220)][i % 3], dtype=np.uint8)
            seg = _rect_segments(*area.x_range, *area.z_range, 0.01)
            scene.add_line_segments(f"/stage/areas/{area.name}", seg, colour, thickness=0.03)
            scene.add_label(
                f"/stage/areas/{area.name}/label",
                f"{area.name}: {' + '.join(area.cameras)}",
                position=(area.x_range[0] + 0.1, 0.02, area.z_range[0] + 0.1),
            )
        centre = np.array([(x0 + x1) / 2, 0.9, (z0 + z1) / 2])
        eyes = np.array([c.center_world for c in cameras.cameras])
        eye = centre + 1.4 * (eyes.mean(axis=0) - centre) + np.array([0.0, 1.5, 0.0])
        self.server.initial_camera.position = tuple(eye)
        self.server.initial_camera.look_at = tuple(centre)
        for cam in cameras.cameras:
            W, H = cam.size_wh
            fov = 2.0 * np.arctan(H / (2.0 * cam.K[1, 1]))
            R_world_cam = cam.R.T
            self._frustums[cam.name] = scene.add_camera_frustum(
                f"/cameras/{cam.name}",
                fov=float(fov),
                aspect=W / H,
                scale=0.6,
                wxyz=quat_wxyz_from_matrix(R_world_cam),
                position=cam.center_world,
                color=(40, 40, 40),
            )
            scene.add_label(f"/cameras/{cam.name}/label", cam.name, position=(0.0, 0.0, 0.0))

    def set_body(self, body: Body) -> None:
        """The estimate and the costume: the subject's full mesh, skinned by her rig."""
        self._body = body
        scene = self.server.scene
        rest = body.skeleton.rest_positions()
        eye = np.tile([1.0, 0.0, 0.0, 0.0], (body.skeleton.num_joints, 1))
        for name, colour, opacity in (("estimate", ESTIMATE_COLOUR, 0.45), ("costume", COSTUME_COLOUR, None)):
            self._bodies[name] = scene.add_mesh_skinned(
                f"/{name}",
                body.full.vertices.astype(np.float32),
                body.full.faces,
                bone_wxyzs=eye,
                bone_positions=rest,
                skin_weights=body.full.weights,
                color=colour,
                opacity=opacity,
                visible=False,
            )

    def _pose(self, name: str, rotations: np.ndarray | None, root: np.ndarray | None) -> None:
        handle = self._bodies.get(name)
        if handle is None or self._body is None:
            return
        if rotations is None or root is None:
            handle.visible = False
            return
        G, P = forward_kinematics(self._body.skeleton, matrix_from_quat_wxyz(rotations)[None], root[None])
        q = quat_wxyz_from_matrix(G[0])
        for j, bone in enumerate(handle.bones):
            bone.wxyz = q[j]
            bone.position = P[0, j]
        handle.visible = True

    def update(self, frame: ShowFrame) -> None:
        """Called by the show for every processed frame; sends what is due."""
        now = time.monotonic()
        e = frame.estimate
        if e.position is not None:
            p = np.array([e.position[0], 0.02, e.position[2]])
            if self._trail and np.linalg.norm(p - self._trail[-1]) > 0.5:
                self._trail.clear()  # a new take (looped footage) or a re-initialisation: no jump line
            self._trail.append(p)
        if now - self._last_pose >= self.pose_period:
            self._last_pose = now
            with self.server.atomic():
                self._pose("estimate", e.rotations, None if e.joints is None else e.joints[0])
                self._pose("costume", e.smoothed_rotations, None if e.smoothed_joints is None else e.smoothed_joints[0])
        if now - self._last_image >= self.image_period:
            self._last_image = now
            for name, handle in self._frustums.items():
                img = frame.images.get(name)
                if img is not None:
                    small = cv2.resize(img, (img.shape[1] // 4, img.shape[0] // 4), interpolation=cv2.INTER_AREA)
                    handle.image = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB)
            if len(self._trail) > 1:
                pts = np.array(self._trail)
                seg = np.stack([pts[:-1], pts[1:]], axis=1)
                self.server.scene.add_line_segments("/trail", seg, (250, 200, 40), thickness=0.02)
