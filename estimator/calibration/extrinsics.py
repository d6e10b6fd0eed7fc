"""Extrinsics of a camera set from simultaneous board views.

1. Board pose per (camera, view) with solvePnP.
2. The world frame from one view of the board lying on the floor, face up: world X = board
   x, world Z = board y, world Y = up (= -board z); the board's origin at `floor_origin`.
   Or the world frame on one camera (`world_camera`: its centre the origin, its x, y, z the
   world's), the floor set later from the board seen in any view (estimator/calibration/floor.py).
3. Cameras that did not see the floor board are chained in through views they shared with
   cameras already placed (relative poses averaged over the shared views).
4. A joint refinement (bundle adjustment) of all camera poses, board poses and the
   cameras' intrinsics (focal lengths, principal point, k1 k2 p1 p2 k3), by scipy
   least_squares on the reprojection error with a robust loss: the views two cameras share
   constrain the intrinsics too.

The share graph (which camera pairs saw the board at once, how often) is returned and used
to explain a camera that cannot be placed.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from estimator.calibration.board import BoardDetection, BoardSpec
from estimator.calibration.intrinsics import CalibrationError, Intrinsics

log = logging.getLogger(__name__)

MIN_SHARED_VIEWS = 2

# Board frame -> world for a board lying face up on the floor (columns: board x, y, z in world).
R_WORLD_FLOORBOARD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class CameraPose:
    """x_cam = R @ X_world + t (metres). rms_px: reprojection RMS after the refinement."""

    R: np.ndarray
    t: np.ndarray
    rms_px: float
    views: int

    @property
    def center_world(self) -> np.ndarray:
        return -self.R.T @ self.t


@dataclass(frozen=True)
class Extrinsics:
    poses: dict[str, CameraPose]
    intrinsics: dict[str, Intrinsics]  # refined jointly with the poses
    shared_views: dict[tuple[str, str], int]  # camera pair (sorted) -> simultaneous board views
    rms_px: float


def _T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t).ravel()
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return _T(R.T, -R.T @ t)


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Average of rigid transforms: rotation mean (chordal L2) and mean translation."""
    R = Rotation.from_matrix(np.stack([T[:3, :3] for T in Ts])).mean().as_matrix()
    return _T(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def board_pose(board: BoardSpec, det: BoardDetection, intr: Intrinsics) -> np.ndarray | None:
    """(4, 4) T_cam_board, or None when the pose cannot be solved."""
    obj = board.object_points()[det.ids]
    ok, rvec, tvec = cv2.solvePnP(obj, det.corners, intr.K, intr.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    return _T(cv2.Rodrigues(rvec)[0], tvec)


def share_graph(detections: dict[str, dict[int, BoardDetection]]) -> dict[tuple[str, str], int]:
    """Camera pair -> number of views in which both found the board."""
    names = sorted(detections)
    out: dict[tuple[str, str], int] = {}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            shared = [v for v, d in detections[a].items() if d.ok and v in detections[b] and detections[b][v].ok]
            out[(a, b)] = len(shared)
    return out


def describe_graph(graph: dict[tuple[str, str], int]) -> str:
    return ", ".join(f"{a}-{b}: {n}" for (a, b), n in sorted(graph.items())) or "no camera pairs"


def calibrate_extrinsics(
    board: BoardSpec,
    intrinsics: dict[str, Intrinsics],
    detections: dict[str, dict[int, BoardDetection]],
    floor_view: int | None,
    floor_origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    more_floor_views: Sequence[int] = (),
    fixed_lenses: frozenset[str] = frozenset(),
    world_camera: str | None = None,
) -> Extrinsics:
    """Camera poses in the world set by the board on the floor in view `floor_view`, or by
    the camera `world_camera`.

    Args:
        intrinsics: camera name -> its intrinsics.
        detections: camera name -> view index -> board found (views with the same index were
            captured at the same moment by the cameras).
        floor_view: the view in which the board lies face up on the floor.
        floor_origin: metres, world position of the board's origin in that view.
        more_floor_views: views of the board lying face up on the floor elsewhere (position
            and turn unknown): they pin down the floor plane, i.e. which way is up.
        fixed_lenses: cameras whose intrinsics stay as given (calibrated before); the others'
            are refined with the poses.
        world_camera: instead of a floor view, the world frame is this camera's own (x right,
            y down, z along its view, metres); no floor views then.
    """
    if (floor_view is None) == (world_camera is None):
        raise CalibrationError("the world frame comes from a floor view or from a world camera: give one of them")
    if world_camera is not None and more_floor_views:
        raise CalibrationError(
            "floor views need the floor's frame: with the world frame on a camera, set the floor afterwards "
            "(vfs cameras set-floor)"
        )
    if world_camera is not None and world_camera not in detections:
        raise CalibrationError(f"world camera {world_camera!r} is none of the session's cameras {sorted(detections)}")
    if board.kind != "charuco":
        raise CalibrationError(
            "extrinsics need a ChArUco board: a plain chessboard's corner order is ambiguous between cameras"
        )
    missing = sorted(set(detections) - set(intrinsics))
    if missing:
        raise CalibrationError(f"no intrinsics for cameras {missing}: calibrate their intrinsics first")
    T_cb: dict[tuple[str, int], np.ndarray] = {}
    for cam, views in detections.items():
        for v, det in views.items():
            if det.ok:
                T = board_pose(board, det, intrinsics[cam])
                if T is not None:
                    T_cb[(cam, v)] = T
    graph = share_graph(detections)
    if world_camera is not None:
        # Hold the board fixed where the world camera saw it best, the world in that camera's
        # frame; the bundle adjustment may move the camera a little, and a rigid change of
        # frame afterwards (which changes no residual) puts it back at the origin.
        seen = [(len(detections[world_camera][v].ids), v) for (c, v) in T_cb if c == world_camera]
        if not seen:
            raise CalibrationError(f"world camera {world_camera!r} found the board in no view")
        floor_view = max(seen)[1]
        T_world_floor = T_cb[(world_camera, floor_view)]
    else:
        T_world_floor = _T(R_WORLD_FLOORBOARD, np.asarray(floor_origin, dtype=float))
    assert floor_view is not None
    placed: dict[str, np.ndarray] = {}  # camera -> T_cam_world
    for cam in detections:
        if (cam, floor_view) in T_cb:
            placed[cam] = T_cb[(cam, floor_view)] @ _inv(T_world_floor)
    if not placed:
        raise CalibrationError(
            f"no camera found the board in the floor view {floor_view}: lay it flat, face up, where at least one "
            "camera sees all of it"
        )
    # Chain the others in through shared views (breadth first, most shared views first).
    while len(placed) < len(detections):
        best: tuple[int, str, str] | None = None
        for cam in detections:
            if cam in placed:
                continue
            for ref in placed:
                n = graph.get(tuple(sorted((cam, ref))), 0)  # type: ignore[arg-type]
                if n >= MIN_SHARED_VIEWS and (best is None or n > best[0]):
                    best = (n, cam, ref)
        if best is None:
            lost = sorted(set(detections) - set(placed))
            raise CalibrationError(
                f"cameras {lost} share fewer than {MIN_SHARED_VIEWS} board views with any placed camera "
                f"({sorted(placed)}); shared views: {describe_graph(graph)}. Show the board to {lost[0]} and a "
                "placed camera at the same time"
            )
        _, cam, ref = best
        rel = [T_cb[(cam, v)] @ _inv(T_cb[(ref, v)]) for (c, v) in T_cb if c == ref and (cam, v) in T_cb]
        placed[cam] = _mean_pose(rel) @ placed[ref]
    floors = [v for v in more_floor_views if v != floor_view]
    ext = _refine(board, intrinsics, detections, T_cb, placed, floor_view, T_world_floor, floors, graph, fixed_lenses)
    if world_camera is None:
        return ext
    anchor = ext.poses[world_camera]
    T_old_new = _inv(_T(anchor.R, anchor.t))  # the new world (the camera's frame) in the old one
    moved = {c: replace(p, R=p.R @ T_old_new[:3, :3], t=p.R @ T_old_new[:3, 3] + p.t) for c, p in ext.poses.items()}
    return replace(ext, poses=moved)


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _refine(
    board: BoardSpec,
    intrinsics: dict[str, Intrinsics],
    detections: dict[str, dict[int, BoardDetection]],
    T_cb: dict[tuple[str, int], np.ndarray],
    placed: dict[str, np.ndarray],
    floor_view: int,
    T_world_floor: np.ndarray,
    floors: list[int],
    graph: dict[tuple[str, str], int],
    fixed_lenses: frozenset[str],
) -> Extrinsics:
    cams = sorted(placed)
    views = sorted({v for (_, v) in T_cb if v != floor_view})
    # Board parameters: 6 (rotation vector, translation) for a held board; 3 (x, z, turn about
    # +Y) for one lying on the floor.
    sizes = {v: 3 if v in floors else 6 for v in views}
    # Initial board poses in the world: the mean over the cameras that saw each view.
    T_wb: dict[int, np.ndarray] = {}
    for v in views:
        Ts = [_inv(placed[c]) @ T_cb[(c, v)] for c in cams if (c, v) in T_cb]
        T_wb[v] = _mean_pose(Ts)
    obs = [(c, v) for (c, v) in T_cb if c in placed]
    obj = board.object_points()

    NI = 9  # fx fy cx cy k1 k2 p1 p2 k3

    def pack() -> np.ndarray:
        parts = []
        for c in cams:
            K, d = intrinsics[c].K, intrinsics[c].dist
            parts += [np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), np.pad(d[:5], (0, 5 - len(d[:5])))]
        for c in cams:
            parts += [cv2.Rodrigues(placed[c][:3, :3])[0].ravel(), placed[c][:3, 3]]
        for v in views:
            if sizes[v] == 3:
                R = T_wb[v][:3, :3] @ R_WORLD_FLOORBOARD.T  # ~ a turn about +Y
                parts += [np.array([T_wb[v][0, 3], T_wb[v][2, 3], np.arctan2(R[0, 2], R[0, 0])])]
            else:
                parts += [cv2.Rodrigues(T_wb[v][:3, :3])[0].ravel(), T_wb[v][:3, 3]]
        return np.concatenate(parts)

    def unpack(
        x: np.ndarray,
    ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict[str, np.ndarray], dict[int, np.ndarray]]:
        lens = {}
        for i, c in enumerate(cams):
            fx, fy, cx, cy, *d = x[NI * i : NI * i + NI]
            lens[c] = (np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), np.array(d))
            if c in fixed_lenses:  # its parameters then move nothing and stay where they started
                lens[c] = (intrinsics[c].K, intrinsics[c].dist)
        x = x[NI * len(cams) :]
        cam_T = {c: _T(cv2.Rodrigues(x[6 * i : 6 * i + 3])[0], x[6 * i + 3 : 6 * i + 6]) for i, c in enumerate(cams)}
        o = 6 * len(cams)
        board_T = {}
        for v in views:
            p = x[o : o + sizes[v]]
            if sizes[v] == 3:
                board_T[v] = _T(_yaw(p[2]) @ R_WORLD_FLOORBOARD, np.array([p[0], 0.0, p[1]]))
            else:
                board_T[v] = _T(cv2.Rodrigues(p[:3])[0], p[3:])
            o += sizes[v]
        board_T[floor_view] = T_world_floor
        return lens, cam_T, board_T

    def residuals(x: np.ndarray) -> np.ndarray:
        lens, cam_T, board_T = unpack(x)
        res = []
        for c, v in obs:
            det = detections[c][v]
            T = cam_T[c] @ board_T[v]
            rvec = cv2.Rodrigues(T[:3, :3])[0]
            proj, _ = cv2.projectPoints(obj[det.ids], rvec, T[:3, 3], *lens[c])
            res.append((proj.reshape(-1, 2) - det.corners).ravel())
        return np.concatenate(res)

    start = (NI + 6) * len(cams)
    where: dict[int, slice] = {}
    for v in views:
        where[v] = slice(start, start + sizes[v])
        start += sizes[v]
    n_params = start
    r_floorboard = cv2.Rodrigues(R_WORLD_FLOORBOARD)[0]
    r_floor, t_floor = cv2.Rodrigues(T_world_floor[:3, :3])[0], T_world_floor[:3, 3].reshape(3, 1)

    def board_pose(x: np.ndarray, v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """View v's board -> world as (rvec, tvec) and their derivative (6, its parameters)."""
        if v == floor_view:
            return r_floor, t_floor, np.zeros((6, 0))
        p = x[where[v]]
        if sizes[v] == 6:
            return p[:3].reshape(3, 1), p[3:].reshape(3, 1), np.eye(6)
        # A floor board: R_WORLD_FLOORBOARD, then a turn of p[2] about +Y and a move to (p[0], 0, p[1]).
        r, t, _, _, dr_dr2, _, _, _, _, dt_dt2 = cv2.composeRT(
            r_floorboard, np.zeros((3, 1)), np.array([[0.0], [p[2]], [0.0]]), np.array([[p[0]], [0.0], [p[1]]])
        )
        d = np.zeros((6, 3))
        d[:3, 2] = dr_dr2[:, 1]
        d[3:, 0], d[3:, 1] = dt_dt2[:, 0], dt_dt2[:, 2]
        return r, t, d

    def jacobian(x: np.ndarray) -> csr_matrix:
        """The residuals' derivatives from projectPoints' own Jacobian, chained through the
        composition of board and camera poses (composeRT): exact, and one projection per
        view instead of one per parameter as finite differences need."""
        lens, _, _ = unpack(x)
        cam_x = x[NI * len(cams) :]
        rows, cols, vals = [], [], []
        r0 = 0
        for c, v in obs:
            det = detections[c][v]
            ci = cams.index(c)
            rb, tb, db = board_pose(x, v)
            rc, tc = cam_x[6 * ci : 6 * ci + 3].reshape(3, 1), cam_x[6 * ci + 3 : 6 * ci + 6].reshape(3, 1)
            r, t, dr_drb, dr_dtb, dr_drc, dr_dtc, dt_drb, dt_dtb, dt_drc, dt_dtc = cv2.composeRT(rb, tb, rc, tc)
            _, J = cv2.projectPoints(obj[det.ids], r, t, *lens[c])
            J_pose = J[:, :6]  # d residual / d (rvec, tvec) of board -> camera
            blocks = [J_pose @ np.block([[dr_drc, dr_dtc], [dt_drc, dt_dtc]])]
            block_cols = [np.arange(NI * len(cams) + 6 * ci, NI * len(cams) + 6 * ci + 6)]
            if c not in fixed_lenses:
                blocks.append(J[:, 6 : 6 + NI])  # fx fy cx cy, then the distortion in NI's order
                block_cols.append(np.arange(NI * ci, NI * ci + NI))
            if db.shape[1]:
                blocks.append(J_pose @ np.block([[dr_drb, dr_dtb], [dt_drb, dt_dtb]]) @ db)
                block_cols.append(np.arange(where[v].start, where[v].stop))
            block, col = np.hstack(blocks), np.concatenate(block_cols)
            n_rows = block.shape[0]
            rows.append(np.repeat(np.arange(r0, r0 + n_rows), len(col)))
            cols.append(np.tile(col, n_rows))
            vals.append(block.ravel())
            r0 += n_rows
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, n_params))

    sol = least_squares(
        residuals,
        pack(),
        jac=jacobian,
        loss="soft_l1",
        f_scale=2.0,
        x_scale="jac",
        max_nfev=300,
        xtol=1e-10,
        # A step that gains less than a millionth of the cost ends it: past that, the steps
        # crawl along directions the views barely fix, moving camera centres by a fraction
        # of their error without changing the reprojection error.
        ftol=1e-6,
    )
    log.info(
        "bundle adjustment: %s after %d evaluations, cost %.3g -> %.3g",
        sol.message,
        sol.nfev,
        0.5 * np.sum(residuals(pack()) ** 2),
        sol.cost,
    )
    lens, cam_T, _ = unpack(sol.x)
    r = residuals(sol.x).reshape(-1, 2)
    per_cam: dict[str, list[float]] = defaultdict(list)
    i = 0
    for c, v in obs:
        n = len(detections[c][v].ids)
        per_cam[c] += list(np.sum(r[i : i + n] ** 2, axis=1))
        i += n
    poses = {
        c: CameraPose(
            cam_T[c][:3, :3], cam_T[c][:3, 3], float(np.sqrt(np.mean(per_cam[c]))), sum(1 for (cc, _) in obs if cc == c)
        )
        for c in cams
    }
    refined = {
        c: intrinsics[c] if c in fixed_lenses else replace(intrinsics[c], K=lens[c][0], dist=lens[c][1]) for c in cams
    }
    return Extrinsics(poses, refined, graph, float(np.sqrt(np.mean(np.sum(r**2, axis=1)))))
