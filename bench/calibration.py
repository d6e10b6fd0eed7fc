"""Calibration accuracy on exact synthetic board footage (issue 6): two camera pairs with lens
distortion, 48 hand-held ChArUco views and the board laid on the floor at 6 places (the first
sets the world origin). Prints per camera the focal-length error of the intrinsics alone and
after the joint refinement, and the pose error (centre, rotation) against the ground truth.
`tests/test_calibration.py` asserts the same session against the issue's targets.
Usage: bench/calibration.py [FLOORS]  (default 6)."""

from __future__ import annotations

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


def main() -> None:
    board = BoardSpec(squares_x=8, squares_y=6, square_m=0.2, marker_m=0.15, dictionary="DICT_4X4_50")
    views = 48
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


if __name__ == "__main__":
    main()
