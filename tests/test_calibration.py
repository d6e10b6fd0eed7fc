"""Calibration on synthetic board footage with exact ground truth (estimator/synth/board.py)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from estimator.calibration.board import BoardDetection, BoardDetector, BoardSpec
from estimator.calibration.extrinsics import calibrate_extrinsics
from estimator.calibration.intrinsics import CalibrationError, calibrate_intrinsics
from estimator.camera import CameraSet
from estimator.synth.board import BoardRenderer, board_poses
from estimator.synth.stage import StageSpec, build_rig

BOARD = BoardSpec(squares_x=8, squares_y=6, square_m=0.2, marker_m=0.15, dictionary="DICT_4X4_50")
VIEWS = 48
FLOORS = 6  # the board laid on the floor: at the origin (view VIEWS), then at 5 other places


@pytest.fixture(scope="module")
def session():
    """Two camera pairs (4 cameras, lens distortion), 48 hand-held views and 6 floor views."""
    rig = build_rig(StageSpec(pairs=(0, 1)))
    dist = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
    rig = CameraSet(tuple(replace(c, dist=dist) for c in rig.cameras), rig.areas)
    poses = board_poses(BOARD, rig, VIEWS, seed=1, floors=FLOORS)
    renderer, detector = BoardRenderer(BOARD, seed=2), BoardDetector(BOARD)
    dets = {c.name: {v: detector.detect(renderer.render(c, p)) for v, p in enumerate(poses)} for c in rig.cameras}
    intr = {
        c.name: calibrate_intrinsics(BOARD, {v: d for v, d in dets[c.name].items() if v < VIEWS}, c.size_wh)
        for c in rig.cameras
    }
    floors = list(range(VIEWS + 1, VIEWS + FLOORS))
    ext = calibrate_extrinsics(BOARD, intr, dets, VIEWS, tuple(poses[VIEWS].t), more_floor_views=floors)
    return rig, poses, dets, intr, ext


def test_intrinsics_recover_the_focal_length(session) -> None:
    rig, _, _, intr, _ = session
    for cam in rig.cameras:
        got = intr[cam.name]
        assert abs(got.K[0, 0] / cam.K[0, 0] - 1) < 0.005 and abs(got.K[1, 1] / cam.K[1, 1] - 1) < 0.005, got.K
        assert got.rms_px < 0.5
        assert abs(got.dist[0] - cam.dist[0]) < 0.02
        assert got.coverage.max() > 0.9  # the views reach the centre of the image
        assert all(isinstance(r, str) and r for r in got.rejected.values())


def test_extrinsics_within_1cm_and_0_2_degrees(session) -> None:
    rig, _, _, _, ext = session
    assert set(ext.poses) == set(rig.names)
    for cam in rig.cameras:
        p = ext.poses[cam.name]
        assert np.linalg.norm(p.center_world - cam.center_world) < 0.01, cam.name
        assert np.degrees(np.linalg.norm(cv2.Rodrigues(p.R @ cam.R.T)[0])) < 0.2, cam.name
        assert p.rms_px < 0.5
        assert abs(ext.intrinsics[cam.name].K[0, 0] / cam.K[0, 0] - 1) < 0.005


def test_bad_inputs_say_why(session) -> None:
    rig, poses, dets, intr, _ = session
    cam = rig.cameras[0]
    blank = np.full((480, 640), 120, np.uint8)
    d = BoardDetector(BOARD).detect(blank)
    assert not d.ok and "no ArUco markers of DICT_4X4_50" in (d.reason or "")
    # A board of another size: too few or no corners, said so.
    img = BoardRenderer(BOARD, seed=3).render(cam, poses[0])
    wrong = BoardDetector(BOARD.model_copy(update={"dictionary": "DICT_5X5_100"})).detect(img)
    assert not wrong.ok and "no ArUco markers of DICT_5X5_100" in (wrong.reason or "")
    few = {v: dets[cam.name][v] for v in list(dets[cam.name])[:3]}
    with pytest.raises(CalibrationError, match="at least 4 needed"):
        calibrate_intrinsics(BOARD, few, cam.size_wh)
    # cam3 saw the board only in the first 20 views, the others only later: nothing shared.
    empty = BoardDetection(np.zeros(0, np.int32), np.zeros((0, 2)), "no board")
    lonely = {n: {v: d if (v < 20) == (n == "cam3") else empty for v, d in views.items()} for n, views in dets.items()}
    with pytest.raises(CalibrationError, match=r"cameras \['cam3'\] share fewer than 2 board views") as exc:
        calibrate_extrinsics(BOARD, intr, lonely, floor_view=VIEWS, floor_origin=tuple(poses[VIEWS].t))
    assert "cam0-cam3: 0" in str(exc.value)
    with pytest.raises(CalibrationError, match="ChArUco"):
        calibrate_extrinsics(BOARD.model_copy(update={"kind": "chessboard"}), intr, dets, VIEWS)
    with pytest.raises(ValueError, match="marker_m"):
        BoardSpec(square_m=0.1, marker_m=0.2)


def test_extrinsics_keep_given_lenses(session) -> None:
    """Lenses calibrated before (here: the true ones) stay exactly as given, and the poses
    still reach the targets."""
    from estimator.calibration.intrinsics import fixed_intrinsics

    rig, poses, dets, _, _ = session
    given = {
        c.name: fixed_intrinsics(BOARD, c.K, c.dist, {v: d for v, d in dets[c.name].items() if v < VIEWS}, c.size_wh)
        for c in rig.cameras
    }
    assert all(g.rms_px < 0.5 and len(g.view_rms_px) >= 10 for g in given.values())
    floors = list(range(VIEWS + 1, VIEWS + FLOORS))
    ext = calibrate_extrinsics(
        BOARD, given, dets, VIEWS, tuple(poses[VIEWS].t), more_floor_views=floors, fixed_lenses=frozenset(rig.names)
    )
    for cam in rig.cameras:
        assert np.array_equal(ext.intrinsics[cam.name].K, cam.K) and np.array_equal(
            ext.intrinsics[cam.name].dist, cam.dist
        )
        p = ext.poses[cam.name]
        assert np.linalg.norm(p.center_world - cam.center_world) < 0.01, cam.name
        assert np.degrees(np.linalg.norm(cv2.Rodrigues(p.R @ cam.R.T)[0])) < 0.2, cam.name


def test_world_on_a_camera_then_the_floor_from_any_view(session) -> None:
    """Held-up views only: the world on cam0 (exactly at the origin), the others where the
    truth put in cam0's frame has them; then the floor from one photo of the board lying on
    it by another camera: every camera where the truth is in that board's frame."""
    from estimator.calibration.extrinsics import board_pose
    from estimator.calibration.floor import floor_frame, reframe, rigid, set_floor
    from estimator.camera import Camera

    rig, poses, dets, intr, _ = session
    held = {c: {v: d for v, d in views.items() if v < VIEWS} for c, views in dets.items()}
    ext = calibrate_extrinsics(BOARD, intr, held, None, world_camera="cam0")
    assert np.allclose(ext.poses["cam0"].R, np.eye(3), atol=1e-9) and np.allclose(ext.poses["cam0"].t, 0, atol=1e-9)

    def errors(got: CameraSet, want: CameraSet, name: str) -> tuple[float, float]:
        a, b = got.camera(name), want.camera(name)
        rot = np.degrees(np.linalg.norm(cv2.Rodrigues(a.R @ b.R.T)[0]))
        return float(np.linalg.norm(a.center_world - b.center_world)), float(rot)

    cams = CameraSet(
        tuple(
            Camera(c.name, c.size_wh, c.fps, ext.intrinsics[c.name].K, ext.intrinsics[c.name].dist, p.R, p.t)
            for c in rig.cameras
            for p in [ext.poses[c.name]]
        ),
        (),
    )
    in_cam0 = reframe(rig, rig.camera("cam0").T_cam_world)
    for name in rig.names:
        centre_m, rot_deg = errors(cams, in_cam0, name)
        assert centre_m < 0.01 and rot_deg < 0.2, (name, centre_m, rot_deg)
    # The first floor photo that a camera other than cam0 took.
    view, by = next((v, c) for v in range(VIEWS, VIEWS + FLOORS) for c in rig.names[1:] if dets[c][v].ok)
    T_cam_board = board_pose(BOARD, dets[by][view], ext.intrinsics[by])
    assert T_cam_board is not None
    floor = set_floor(cams, [(by, T_cam_board)])
    truth = reframe(rig, floor_frame([rigid(poses[view].R, poses[view].t)]))
    for name in rig.names:
        centre_m, rot_deg = errors(floor, truth, name)
        assert centre_m < 0.02 and rot_deg < 0.25, (name, centre_m, rot_deg)
    face_down = T_cam_board @ rigid(np.diag([1.0, -1.0, -1.0]), np.zeros(3))
    with pytest.raises(CalibrationError, match="below the floor"):
        set_floor(cams, [(by, face_down)])
    with pytest.raises(CalibrationError, match="floor views need the floor's frame"):
        calibrate_extrinsics(BOARD, intr, dets, None, more_floor_views=[VIEWS], world_camera="cam0")
    with pytest.raises(CalibrationError, match="none of the session's cameras"):
        calibrate_extrinsics(BOARD, intr, held, None, world_camera="cam9")
    with pytest.raises(CalibrationError, match="give one of them"):
        calibrate_extrinsics(BOARD, intr, held, None)
