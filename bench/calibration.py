"""Calibration accuracy on exact synthetic board footage (issue 6): two camera pairs with lens
distortion, 48 hand-held ChArUco views and the board laid on the floor at 6 places (the first
sets the world origin). Prints per camera the focal-length error of the intrinsics alone and
after the joint refinement, and the pose error (centre, rotation) against the ground truth.
`tests/test_calibration.py` asserts the same session against the issue's targets.
Usage: bench/calibration.py [FLOORS]  (default 6).

`bench/calibration.py real`: the chessboard detectors on the real photos of
../shared/data/calibration/real-chessboard, per photo: what `BoardDetector` finds and its
time, beside the single detector used before (OpenCV's SB detector with normalisation on
the full image) in the same run; then each camera's lens against the reference.

`bench/calibration.py world-camera`: the same synthetic session without its floor views, the
world on cam0 (`--world-camera`), every camera against the truth put in cam0's frame; then
the floor set from each floor photo alone (`vfs cameras set-floor`, by the camera that saw
it), and from all of them, against the truth in that board's frame."""

from __future__ import annotations

import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator.calibration.board import BoardDetector, BoardSpec
from estimator.calibration.extrinsics import calibrate_extrinsics
from estimator.calibration.intrinsics import calibrate_intrinsics
from estimator.camera import CameraSet
from estimator.synth.board import BoardRenderer, board_poses
from estimator.synth.stage import StageSpec, build_rig

BOARD = BoardSpec(squares_x=8, squares_y=6, square_m=0.2, marker_m=0.15, dictionary="DICT_4X4_50")
VIEWS = 48


def world_camera() -> None:
    from estimator.calibration.extrinsics import board_pose
    from estimator.calibration.floor import floor_frame, reframe, rigid, set_floor
    from estimator.camera import Camera

    floors = 6
    rig = build_rig(StageSpec(pairs=(0, 1)))
    rig = CameraSet(tuple(replace(c, dist=np.array([-0.12, 0.05, 0.0, 0.0, 0.0])) for c in rig.cameras), rig.areas)
    poses = board_poses(BOARD, rig, VIEWS, seed=1, floors=floors)
    renderer, detector = BoardRenderer(BOARD, seed=2), BoardDetector(BOARD)
    dets = {c.name: {v: detector.detect(renderer.render(c, p)) for v, p in enumerate(poses)} for c in rig.cameras}
    held = {c: {v: d for v, d in views.items() if v < VIEWS} for c, views in dets.items()}
    intr = {c.name: calibrate_intrinsics(BOARD, held[c.name], c.size_wh) for c in rig.cameras}
    ext = calibrate_extrinsics(BOARD, intr, held, None, world_camera="cam0")
    cams = CameraSet(
        tuple(
            Camera(c.name, c.size_wh, c.fps, ext.intrinsics[c.name].K, ext.intrinsics[c.name].dist, p.R, p.t)
            for c in rig.cameras
            for p in [ext.poses[c.name]]
        ),
        (),
    )

    def row(label: str, got: CameraSet, want: CameraSet) -> None:
        cells = []
        for c in want.cameras:
            a = got.camera(c.name)
            rot = np.degrees(np.linalg.norm(cv2.Rodrigues(a.R @ c.R.T)[0]))
            cells.append(f"{np.linalg.norm(a.center_world - c.center_world) * 100:.2f} cm {rot:.3f} deg")
        print(f"{label:28} | " + " | ".join(cells))

    print(f"board: {BOARD.describe()}; {VIEWS} held views, world on cam0; host {platform.node()}")
    print(f"{'':28} | " + " | ".join(f"{n:18}" for n in rig.names))
    row("relative to cam0", cams, reframe(rig, rig.camera("cam0").T_cam_world))
    boards = []
    for v in range(VIEWS, VIEWS + floors):
        for name in rig.names:
            if dets[name][v].ok:
                T = board_pose(BOARD, dets[name][v], ext.intrinsics[name])
                if T is None:
                    continue
                boards.append((v, name, T))
                truth = reframe(rig, floor_frame([rigid(poses[v].R, poses[v].t)]))
                row(f"floor: view {v} by {name}", set_floor(cams, [(name, T)]), truth)
    v0 = boards[0][0]
    truth = reframe(rig, floor_frame([rigid(poses[v0].R, poses[v0].t)]))
    row(f"floor: all {len(boards)} photos", set_floor(cams, [(n, T) for _, n, T in boards]), truth)


def main() -> None:
    board = BOARD
    views = VIEWS
    floors = int(sys.argv[1]) if len(sys.argv) > 1 else 6  # floor placements of the board (first: origin)
    rig = build_rig(StageSpec(pairs=(0, 1)))
    rig = CameraSet(tuple(replace(c, dist=np.array([-0.12, 0.05, 0.0, 0.0, 0.0])) for c in rig.cameras), rig.areas)
    t0 = time.perf_counter()
    poses = board_poses(board, rig, views, seed=1, floors=floors)
    renderer, detector = BoardRenderer(board, seed=2), BoardDetector(board)
    dets = {c.name: {v: detector.detect(renderer.render(c, p)) for v, p in enumerate(poses)} for c in rig.cameras}
    t1 = time.perf_counter()
    intr = {
        c.name: calibrate_intrinsics(board, {v: d for v, d in dets[c.name].items() if v < views}, c.size_wh)
        for c in rig.cameras
    }
    t2 = time.perf_counter()
    ext = calibrate_extrinsics(
        board, intr, dets, views, tuple(poses[views].t), more_floor_views=range(views + 1, views + floors)
    )
    t3 = time.perf_counter()
    print(f"board: {board.describe()}; {views} held views + {floors} on the floor")
    print(f"render + detect {t1 - t0:.1f} s, intrinsics {t2 - t1:.1f} s, extrinsics {t3 - t2:.1f} s")
    print("camera | views used | rejected | focal err % (intrinsics / refined) | centre err cm | rot. err deg | rms px")
    for c in rig.cameras:
        i, p = intr[c.name], ext.poses[c.name]
        f0 = (i.K[0, 0] / c.K[0, 0] - 1) * 100
        f1 = (ext.intrinsics[c.name].K[0, 0] / c.K[0, 0] - 1) * 100
        dc = np.linalg.norm(p.center_world - c.center_world) * 100
        da = np.degrees(np.linalg.norm(cv2.Rodrigues(p.R @ c.R.T)[0]))
        print(
            f"{c.name:6} | {len(i.view_rms_px):10} | {len(i.rejected):8} | {f0:+17.3f} / {f1:+.3f} | "
            f"{dc:13.2f} | {da:16.3f} | {p.rms_px:.3f}"
        )
    print("shared views: " + ", ".join(f"{a}-{b} {n}" for (a, b), n in sorted(ext.shared_views.items())))


def real_photos() -> None:
    import json

    folder = Path(__file__).resolve().parents[2] / "shared" / "data" / "calibration" / "real-chessboard"
    if not folder.is_dir():
        sys.exit(f"no real photos at {folder}")
    ref = json.loads((folder / "reference.json").read_text())["cameras"]
    board = BoardSpec(kind="chessboard", squares_x=5, squares_y=8, square_m=0.06, marker_m=None)
    detector = BoardDetector(board)
    print(f"board: {board.describe()}; host {platform.node()}, load {os.getloadavg()[0]:.2f}")
    print("camera | photos | found before / now | s per photo before / now | fx err % | cx, cy err px | rms px")
    for cam in sorted(ref):
        photos = sorted((folder / cam).glob("*.jpg"))
        found_before = found_now = 0
        t_before = t_now = 0.0
        dets = {}
        for v, path in enumerate(photos):
            grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if grey is None:
                sys.exit(f"{path} cannot be read as an image")
            t0 = time.perf_counter()
            ok, _ = cv2.findChessboardCornersSB(grey, board.inner_corners, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            t1 = time.perf_counter()
            dets[v] = detector.detect(grey)
            t2 = time.perf_counter()
            found_before += bool(ok)
            found_now += dets[v].ok
            t_before += t1 - t0
            t_now += t2 - t1
            size = (grey.shape[1], grey.shape[0])
        K = calibrate_intrinsics(board, dets, size)
        n = len(photos)
        print(
            f"{cam:6} | {n:6} | {found_before:12} / {found_now} | {t_before / n:18.3f} / {t_now / n:.3f} | "
            f"{(K.K[0, 0] / ref[cam]['fx'] - 1) * 100:+8.2f} | "
            f"{K.K[0, 2] - ref[cam]['cx']:+6.1f}, {K.K[1, 2] - ref[cam]['cy']:+6.1f} | {K.rms_px:.3f}"
        )


if __name__ == "__main__":
    if sys.argv[1:2] == ["real"]:
        real_photos()
    elif sys.argv[1:2] == ["world-camera"]:
        world_camera()
    else:
        main()
