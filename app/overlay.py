"""Camera frames with the estimated silhouette contour drawn on them (the paper's Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from app.records import records_by_frame
from app.synth import load_footage
from estimator.body import Body, skin
from estimator.camera import Camera
from estimator.posture.render.raster import RasterRenderer
from estimator.skeleton import matrix_from_quat_wxyz


def silhouette(body: Body, record: dict, camera: Camera, key: str = "") -> np.ndarray | None:
    """(H, W) uint8 mask of the body posed as in a JSON Lines record (estimate or truth);
    `key="smoothed"` takes the smoothed posture."""
    src = record.get(key) if key else record
    if not src or not src.get("rotations") or not src.get("position"):
        return None
    R = matrix_from_quat_wxyz(np.array([src["rotations"][n] for n in body.skeleton.names]))[None]
    root = np.array(src["position"], dtype=np.float64)[None]
    verts = skin(body.match, body.skeleton, R, root)
    W, H = camera.size_wh
    return RasterRenderer(body.match.faces).render(verts, camera, 1.0, (0, 0, W, H))[0]


def draw_overlays(
    body: Body, footage: Path, estimates: Path, frames: list[int], out_dir: Path, with_truth: bool = True
) -> list[Path]:
    """PNG per frame, cameras side by side: the estimate's contour in white, the ground
    truth's (when the footage has one) in green, the smoothed posture's in yellow."""
    cameras, videos = load_footage(footage)
    est = records_by_frame(estimates)
    gt_path = footage / "ground_truth.jsonl"
    gt = records_by_frame(gt_path) if with_truth and gt_path.is_file() else {}
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for f in frames:
        if f not in est:
            raise ValueError(f"frame {f} has no estimate in {estimates}")
        tiles = []
        for cam in cameras.cameras:
            img = cv2.cvtColor(videos[cam.name][f], cv2.COLOR_GRAY2BGR)
            for rec, key, colour in (
                (gt.get(f), "", (0, 200, 0)),
                (est[f], "smoothed", (0, 220, 255)),
                (est[f], "", (255, 255, 255)),
            ):
                if rec is None:
                    continue
                mask = silhouette(body, rec, cam, key)
                if mask is not None:
                    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                    cv2.drawContours(img, contours, -1, colour, 1, cv2.LINE_AA)
            score = est[f].get("camera_scores", {}).get(cam.name)
            label = f"{cam.name} frame {f}" + (f" score {score:.2f}" if score is not None else "")
            cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        path = out_dir / f"overlay_{f:05d}.png"
        cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
        written.append(path)
    return written
