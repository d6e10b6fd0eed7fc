"""One frame set in, one estimate out: the whole method of the paper in one object.

Per frame (`Pipeline.update` = `finish(fit(observe(frame_set)))`; `observe` is steps 1-2,
which touch only per-camera state, `fit` steps 3-4 and `finish` step 5, which touches only
the playback, so an application may observe the next frame set and finish the last one
while the current one is fitted, as `app.estimate.pipelined` does):
  1. foreground silhouette per camera (silhouette.py)
  2. KLT tracking per camera; tracking starts on a large enough silhouette (tracking.py,
     paper 4.3)
  3. global position G on the plane H from the area's camera pair (position.py, eq. 2)
  4. every `posture_every`-th frame: candidates near the last posture (d1, d2), their
     silhouettes rendered at G (render/), scored with shifts (similarity.py, eqs. 4-5),
     searched with the two-level tree (search.py, 4.2)
  5. smooth motion: the recorded sequence re-timed to the estimates (smoothing.py, 6.1)

The silhouette fit also anchors the tracker: the best shift per camera tells where the
body centre really is in that image, which corrects the (biased) mean of the tracked
corners for the following frames.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from estimator.blend import blended_postures
from estimator.body import Body, SkinnedMesh, decimate, skin
from estimator.camera import Area, Camera, CameraSet
from estimator.config import EstimatorConfig
from estimator.contour import observed_contour_distance
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameFit, FrameSet, Observation
from estimator.heading import root_heading, turn_about_vertical, turn_root, yaw_matrices
from estimator.limbs import best_turns, limb_chains, turned_joints, with_limb
from estimator.observer import CameraObserver, matching_size_wh
from estimator.position import AreaSelector, position_from_pixels, tracking_cameras
from estimator.render import SilhouetteRenderer, make_renderer
from estimator.render.fused import FusedScorer, pack_camera, project_points
from estimator.render.fused import supports as fused_supports
from estimator.render.projection import project_scaled
from estimator.search import (
    SearchResult,
    coarse_clusters,
    d2,
    exhaustive_search,
    near_postures,
    nearest_by_d2,
    orthographic_joints,
    successor_table,
    two_level_search,
)
from estimator.silhouette import downscale_mask
from estimator.similarity import best_shift_scores
from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz, posture_vectors, wrap_angle
from estimator.smoothing import RetimedPlayback
from estimator.tracking import TrackState

log = logging.getLogger(__name__)

#: x and z signs of the corners of a box about G: the four low corners, then the high ones.
_BOX_XZ_SIGNS = np.array([[sx, sz] for _ in range(2) for sx in (-1.0, 1.0) for sz in (-1.0, 1.0)])


def prototype_vertices(
    body: Body, dictionary: PostureDictionary, batch: int = 64, mesh: SkinnedMesh | None = None
) -> np.ndarray:
    """(P, V, 3) float32 metres: the matching mesh (or `mesh`, skinned to the body's
    skeleton) posed in every prototype, root at the origin (body frame). Precomputed once
    so that no skinning happens per frame."""
    mesh = body.match if mesh is None else mesh
    P = dictionary.num_prototypes
    out = np.empty((P, mesh.num_vertices, 3), np.float32)
    for a in range(0, P, batch):
        R = matrix_from_quat_wxyz(dictionary.rotations[a : a + batch])
        out[a : a + batch] = skin(mesh, body.skeleton, R, np.zeros((R.shape[0], 3)))
    return out


def _decimated(mesh: SkinnedMesh, faces: int) -> SkinnedMesh:
    """`mesh` decimated to about `faces` faces; `mesh` itself for 0 or no fewer faces."""
    return mesh if faces == 0 else decimate(mesh, faces)


@dataclass(frozen=True)
class MatchingMesh:
    """A mesh candidate silhouettes are drawn with: its prototype vertices (P, V, 3) float32
    (body frame), the fused scorer (raster renderer with `search.fused`, else None) and
    the renderer of the unfused path."""

    proto_vertices: np.ndarray
    fused: FusedScorer | None
    renderer: SilhouetteRenderer

    @staticmethod
    def build(body: Body, dictionary: PostureDictionary, config: EstimatorConfig, mesh: SkinnedMesh) -> MatchingMesh:
        verts = prototype_vertices(body, dictionary, mesh=mesh)
        fused = config.renderer == "raster" and config.search.fused
        return MatchingMesh(
            verts, FusedScorer(mesh.faces, verts) if fused else None, make_renderer(config.renderer, mesh.faces)
        )


#: (camera, region R (x, y, w, h) at the matching resolution, observed silhouette in R)
View = tuple[Camera, tuple[int, int, int, int], np.ndarray]


@dataclass(frozen=True)
class FrameSearch:
    """One frame's search problem: candidate prototype indices (sorted by d2), the yaw
    (radians) each is turned by, their pairwise d2, and `score(positions) -> similarities`;
    per_camera collects, for every scored position, camera -> (score, best shift in
    matching pixels)."""

    candidates: np.ndarray
    yaws: np.ndarray
    pairwise_d2: np.ndarray
    score: Callable[[np.ndarray], np.ndarray]
    per_camera: dict[int, dict[str, tuple[float, np.ndarray]]]
    scale: float


@dataclass(frozen=True)
class PostureFit:
    """The winner of one frame's search."""

    prototype: int
    yaw: float  # radians about +Y applied to the prototype's root
    score: float
    camera_scores: dict[str, float]
    shifts_px: dict[str, np.ndarray]  # camera pixels (dx, dy) of the best shift
    # (J, 4) wxyz local rotations where they are not the prototype's own (blending, arm
    # recombination: the prototype's torso and legs with other prototypes' arms), else None.
    rotations: np.ndarray | None = None


#: One frame's local search and its outcome (the candidates beyond-the-dictionary steps draw on).
LocalSearch = tuple[FrameSearch, SearchResult]


def _by_score(result: SearchResult) -> list[int]:
    """The scored candidate positions, best first."""
    return sorted(result.scores, key=lambda pos: -result.scores[pos])


class Pipeline:
    """Stateful estimator: `update(frame_set) -> Estimate`, `reset()`.

    Args:
        body: the subject's body.
        dictionary: her posture dictionary (same rig as the body).
        cameras: calibrated cameras with areas.
        config: algorithm parameters.
        backgrounds: camera name -> (H, W) or (N, H, W) grey empty-stage images.
        map_cameras: how per-camera work (foreground, tracking) is mapped over the
            cameras: the builtin `map` (default), or an executor's `map` from the
            application, which owns the threads (OpenCV releases the GIL).
    """

    def __init__(
        self,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
        map_cameras: Callable[..., Iterable[Any]] = map,
    ) -> None:
        if tuple(dictionary.joint_names) != tuple(body.skeleton.names):
            raise ValueError("the dictionary was built for another rig than the body's; rebuild it with this body")
        # The per-camera half first: it checks the backgrounds before the costly set-up.
        self.observer = CameraObserver(cameras, config, backgrounds, map_cameras)
        self.body = body
        self.dictionary = dictionary
        self.cameras = cameras
        self.config = config
        # The raster renderer's silhouettes are scored without leaving compiled code.
        match = _decimated(body.match, config.search.matching_faces)
        self.mesh = MatchingMesh.build(body, dictionary, config, match)
        self.proto_vertices = self.mesh.proto_vertices
        # The whole-dictionary pass ranks its representatives among themselves only, so a
        # coarser mesh does (decimated from the matching mesh, same skin weights).
        rep = _decimated(match, config.search.global_rep_faces)
        self._rep_mesh = self.mesh if rep is match else MatchingMesh.build(body, dictionary, config, rep)
        # Postures beyond the dictionary's (estimator/limbs.py) are skinned from this mesh.
        self._match_mesh = match
        self._arm_chains = limb_chains(body.skeleton)
        unknown = [n for n in config.search.refine_joints if n not in body.skeleton.names]
        if unknown:
            raise ValueError(
                f"search.refine_joints: {unknown} are not joints of the body's rig; its joints: {body.skeleton.names}"
            )
        self._refine_joints = body.skeleton.indices(config.search.refine_joints)
        horizontal = np.linalg.norm(self.proto_vertices[..., [0, 2]], axis=-1)
        self._proto_radius = horizontal.max(axis=1).astype(np.float64)  # (P,) metres about the root
        self._proto_y_range = np.stack(
            [self.proto_vertices[..., 1].min(axis=1), self.proto_vertices[..., 1].max(axis=1)], axis=1
        ).astype(np.float64)
        seq_R = matrix_from_quat_wxyz(dictionary.sequence_rotations)
        idx = body.skeleton.indices(dictionary.posture_joints)
        self._heading_free = config.search.heading == "free"
        self._proto_heading = root_heading(matrix_from_quat_wxyz(dictionary.rotations[:, 0]))
        self.playback = RetimedPlayback(
            dictionary.sequence_rotations, posture_vectors(seq_R, idx), dictionary.frame_time, config.smoothing
        )
        self.areas = AreaSelector(cameras)
        s = config.search.matching_scale
        self._camera_packs = {c.name: pack_camera(c, s) if fused_supports(c) else None for c in cameras.cameras}
        self.backgrounds = self.observer.backgrounds
        self.trackers = self.observer.trackers
        self._posture_joint_idx = idx
        horizon = round(config.search.successor_s / dictionary.frame_time)
        self._successors = successor_table(
            dictionary.sequence_labels,
            dictionary.sequence_file,
            horizon,
            config.search.max_successors,
            dictionary.num_prototypes,
        )
        # Whole-dictionary search: clusters of root-relative joints turned to face +Z.
        joints = dictionary.joints_body[:, idx] - dictionary.joints_body[:, :1]
        facing = turn_about_vertical(joints, -self._proto_heading)
        self._cluster_reps, self._cluster_labels = coarse_clusters(
            facing.reshape(len(facing), -1),
            min(config.search.global_clusters, max(1, dictionary.num_prototypes // config.search.global_cluster_min)),
        )
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self.areas.reset()
        self.playback.reset()
        self.offsets = {n: np.zeros(2) for n in self.cameras.names}
        self.position: np.ndarray | None = None
        self.posture: int | None = None
        self.yaw = 0.0  # radians the current prototype is turned by (heading-free matching)
        self.rotations: np.ndarray | None = None  # (J, 4) wxyz where not the prototype's (arm recombination)
        self._since_init = 0
        self._last_global_t: float | None = None
        self._pending_reps: np.ndarray | None = None  # a split whole-dictionary pass's first half
        self._small_masks: tuple[object, dict[str, np.ndarray]] = (None, {})
        self._contour_distances: tuple[object, dict[str, np.ndarray]] = (None, {})
        self._last_t: float | None = None
        self._last_score: tuple[float | None, dict[str, float]] = (None, {})

    # ------------------------------------------------------------------ stages
    def _target_px(self, name: str, state: TrackState) -> np.ndarray:
        assert state.position_px is not None
        return state.position_px + self.offsets[name]

    def _locate(self, states: dict[str, TrackState], dt: float) -> tuple[np.ndarray | None, Area | None]:
        usable = {n for n, s in states.items() if s.active}
        previous_area = self.areas.current
        area = self.areas.choose(self.position, usable)
        if area is None:
            return None, None
        hb = self.body.hb
        names = tracking_cameras(area, usable)
        try:
            g = position_from_pixels(self.cameras, names, np.array([self._target_px(n, states[n]) for n in names]), hb)
        except ValueError as exc:
            log.debug("no position: %s", exc)
            return None, None
        g_old = None
        old_names = [] if previous_area is None else tracking_cameras(previous_area, usable)
        if previous_area is not area and len(old_names) >= 2:
            try:
                g_old = position_from_pixels(
                    self.cameras, old_names, np.array([self._target_px(n, states[n]) for n in old_names]), hb
                )
            except ValueError:
                g_old = None
        return self.areas.smooth(area, g, g_old, dt), area

    def _initial_posture(self) -> int:
        return int(self.dictionary.sequence_labels[0])

    def _matching_masks(self, masks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The frame's foreground masks at the matching resolution: made by `observe`, or
        here for masks that did not come from it (benchmarks and tests that call the
        search directly)."""
        if self._small_masks[0] is not masks:
            s = self.config.search.matching_scale
            small = {}
            for n, fg in masks.items():
                x, y, w, h = cv2.boundingRect(np.ascontiguousarray(fg, dtype=bool).view(np.uint8))
                box = (x, y, x + w, y + h) if w else None
                small[n] = downscale_mask(fg, matching_size_wh(self.cameras.camera(n), s), box)
            self._small_masks = (masks, small)
        return self._small_masks[1]

    def _observed_contours(self, masks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Per camera, the distance of each matching pixel to the observed outline, for the
        contour term (`estimator.contour`; once per frame)."""
        if self._contour_distances[0] is not masks:
            tau = self.config.search.contour_px
            small = self._matching_masks(masks)
            self._contour_distances = (masks, {n: observed_contour_distance(m, tau) for n, m in small.items()})
        return self._contour_distances[1]

    def _views(
        self,
        g: np.ndarray,
        area: Area,
        masks: dict[str, np.ndarray],
        protos: np.ndarray,
        vertices: np.ndarray | None = None,
    ) -> list[View]:
        """Per camera of the area that sees the body: (camera, region R at the matching
        resolution, observed silhouette in R). R is the image of the upright cylinder about
        G that holds every prototype of the set (precomputed radius and height range; or
        every mesh of `vertices`, body frame, rooted at `protos`' hip heights), plus the
        shifts. rho_out depends on R, so scores compare only within one set; winners of
        different sets are re-scored together (`_fit_among`)."""
        cfg = self.config.search
        s = cfg.matching_scale
        small = self._matching_masks(masks)
        heights = self.dictionary.root_height[protos]
        if vertices is None:
            r = self._proto_radius[protos].max()
            y_lo = (heights + self._proto_y_range[protos, 0]).min()
            y_hi = (heights + self._proto_y_range[protos, 1]).max()
        else:
            r = float(np.linalg.norm(vertices[..., [0, 2]], axis=-1).max())
            y_lo = (heights + vertices[..., 1].min(axis=1)).min()
            y_hi = (heights + vertices[..., 1].max(axis=1)).max()
        box = np.empty((8, 3))  # the cylinder's bounding box: corners (+-r, lo/hi, +-r) about G
        box[:, 0] = g[0] + r * _BOX_XZ_SIGNS[:, 0]
        box[:4, 1] = y_lo
        box[4:, 1] = y_hi
        box[:, 2] = g[2] + r * _BOX_XZ_SIGNS[:, 1]
        margin = cfg.shift_px + 1
        views = []
        for n in area.cameras:
            cam = self.cameras.camera(n)
            pack = self._camera_packs[n]
            px = project_scaled(box, cam, s) if pack is None else project_points(box, pack)
            ok = np.isfinite(px).all(axis=1)
            if not ok.all():
                if not ok.any():
                    continue
                px = px[ok]
            lo, hi = px.min(axis=0), px.max(axis=0)
            W, H = matching_size_wh(cam, s)
            x0, y0 = max(math.floor(lo[0]) - margin, 0), max(math.floor(lo[1]) - margin, 0)
            x1, y1 = min(math.ceil(hi[0]) + margin, W - 1), min(math.ceil(hi[1]) + margin, H - 1)
            if x1 <= x0 or y1 <= y0:
                continue  # the body is outside this view
            views.append((cam, (x0, y0, x1 - x0 + 1, y1 - y0 + 1), small[n][y0 : y1 + 1, x0 : x1 + 1]))
        return views

    def _posed_vertices(self, g: np.ndarray, protos: np.ndarray, yaws: np.ndarray, verts: np.ndarray) -> np.ndarray:
        """(B, V, 3) float32 metres, world: body-frame meshes `verts` (B, V, 3) turned by
        `yaws` and placed at G, each root at its prototype's hip height."""
        if np.any(yaws != 0.0):
            verts = np.einsum("nab,nvb->nva", yaw_matrices(yaws).astype(np.float32), verts)
        return verts + self._root_offsets(g, protos)[:, None].astype(np.float32)

    def _root_offsets(self, g: np.ndarray, protos: np.ndarray) -> np.ndarray:
        """(B, 3) metres: where each prototype's root goes (G's x and z, its own hip height)."""
        out = np.empty((len(protos), 3))
        out[:, 0] = g[0]
        out[:, 1] = self.dictionary.root_height[protos]
        out[:, 2] = g[2]
        return out

    def _scorer(
        self,
        g: np.ndarray,
        area: Area,
        masks: dict[str, np.ndarray],
        protos: np.ndarray,
        yaws: np.ndarray,
        mesh: MatchingMesh | None = None,
        vertices: np.ndarray | None = None,
    ) -> tuple[Callable[[np.ndarray], np.ndarray], dict[int, dict[str, tuple[float, np.ndarray]]]]:
        """`score(positions) -> summed similarities` over the set (protos, yaws) posed at G,
        drawn with `mesh` (default: the matching mesh), and the dict it fills with
        per-camera scores and best shifts. `vertices` (B, V, 3) float32, body frame: the
        matching mesh in postures that are no prototype (arm recombinations), one per
        entry of `protos`, which then give only the hip heights."""
        cfg = self.config.search
        s = cfg.matching_scale
        mesh = self.mesh if mesh is None else mesh
        views = self._views(g, area, masks, protos, vertices)
        per_cam: dict[int, dict[str, tuple[float, np.ndarray]]] = {}
        fused = mesh.fused if all(fused_supports(cam) for cam, _, _ in views) else None
        if fused is not None and vertices is not None:
            fused = fused.posed_as(vertices)
        contours: list[np.ndarray] | None = None
        if cfg.contour_weight > 0:
            distances = self._observed_contours(masks)
            contours = [distances[cam.name][y : y + h, x : x + w] for cam, (x, y, w, h), _ in views]
        if fused is not None and views:
            packed = FusedScorer.views(
                [v[0] for v in views],
                s,
                [v[1] for v in views],
                [v[2] for v in views],
                cfg.shift_px,
                [self._camera_packs[v[0].name] for v in views],
                cfg.similarity,
                None if contours is None else (contours, cfg.contour_px, cfg.contour_weight),
            )
            offsets = self._root_offsets(g, protos)

            def score_fused(idx: np.ndarray) -> np.ndarray:
                rows = idx if vertices is not None else protos[idx]
                sc, sh = fused.score(packed, rows, yaws[idx], offsets[idx])
                for k, (i, row) in enumerate(zip(idx.tolist(), sc.tolist(), strict=True)):
                    per_cam[i] = {n: (row[c], sh[k, c]) for c, n in enumerate(packed.names)}
                return sc.sum(axis=1)

            return score_fused, per_cam

        verts = self._posed_vertices(g, protos, yaws, mesh.proto_vertices[protos] if vertices is None else vertices)

        def score(idx: np.ndarray) -> np.ndarray:
            total = np.zeros(len(idx))
            for c, (cam, roi, obs) in enumerate(views):
                masks_c = mesh.renderer.render(verts[idx], cam, s, roi)
                contour = None if contours is None else (contours[c], cfg.contour_px, cfg.contour_weight)
                sc, sh = best_shift_scores(masks_c, obs, cfg.shift_px, cfg.similarity, contour)
                total += sc
                for i, v, d in zip(idx, sc, sh, strict=True):
                    per_cam.setdefault(int(i), {})[cam.name] = (float(v), d)
            return total

        return score, per_cam

    def prepare_search(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], everything: bool = False
    ) -> FrameSearch:
        """Candidates for this frame and the function that scores them (renders their
        silhouettes at G in the area's cameras and matches them with shifts). With
        `everything`, every prototype is a candidate at its recorded heading (initial
        search)."""
        cfg = self.config.search
        s = cfg.matching_scale
        prev = self.posture if self.posture is not None else self._initial_posture()
        P = self.dictionary.num_prototypes
        # Near the last posture, every prototype is turned by the same yaw as the last
        # one, so the headings they differ by in the recordings (a turn) are kept.
        yaw_all = np.full(P, self.yaw if self._heading_free and not everything else 0.0)
        if everything:
            cands = np.arange(P)
            pd2 = np.zeros((0, 0))
            yaws = yaw_all
        else:
            near = near_postures(self.dictionary.vectors, prev, math.radians(cfg.d1_max_deg))
            # What followed the last posture in her recordings: fast changes (an arm coming
            # down, a bow) that the d2-nearest n would reach only over many frames.
            # Set operations as boolean look-ups (numpy's setdiff1d and isin sort, and cost
            # more than the rest of the selection on these small arrays).
            succ = self._successors[prev]
            in_near = np.zeros(P, bool)
            in_near[near] = True
            pool = np.concatenate([near, np.unique(succ[~in_near[succ]])])
            ortho = self._ortho(g, area, pool, yaw_all[pool])
            rows = nearest_by_d2(ortho[:, : near.size], int(np.flatnonzero(near == prev)[0]), cfg.n_candidates)
            is_succ = np.zeros(P, bool)
            is_succ[succ] = True
            succ_rows = np.flatnonzero(is_succ[pool])
            in_rows = np.zeros(pool.size, bool)
            in_rows[rows] = True
            rows = np.concatenate([rows, succ_rows[~in_rows[succ_rows]]])
            cands = pool[rows]
            yaws = yaw_all[cands]
            pd2 = d2(ortho[:, rows], ortho[:, rows])
        score, per_cam = self._scorer(g, area, masks, cands, yaws)
        return FrameSearch(cands, np.asarray(yaws, np.float64), pd2, score, per_cam, s)

    def _ortho(self, g: np.ndarray, area: Area, protos: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """(C, B, N_b, 2) pixels: posture joints of `protos`, turned by `yaws`, projected
        orthographically into the area's cameras at G's distance (for d2)."""
        joints = self.dictionary.joints_body[protos][:, self._posture_joint_idx]
        if np.any(yaws != 0.0):
            joints = turn_about_vertical(joints, yaws)
        cams = [self.cameras.camera(n) for n in area.cameras]
        depth = [float(np.linalg.norm(g - c.center_world)) for c in cams]
        return orthographic_joints(joints, cams, depth, self.config.search.matching_scale)

    def _search(self, fsr: FrameSearch, exhaustive: bool, stage: str = "local") -> SearchResult:
        """The two-level tree (or every candidate) over `fsr`; `stage` names which search
        this is ("local": near the last posture; "cluster": the whole-dictionary one)."""
        cfg = self.config.search
        if exhaustive:
            return exhaustive_search(len(fsr.candidates), fsr.score)
        return two_level_search(len(fsr.candidates), fsr.pairwise_d2, fsr.score, cfg.tree_step, cfg.tree_top)

    def _estimate_posture(self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray]) -> PostureFit:
        """Best (prototype, yaw) at G with its total and per-camera scores and best shifts."""
        cfg = self.config.search
        first = self.posture is None
        local: LocalSearch | None = None
        if first and self._heading_free and self.config.initial_posture == "first":
            # She starts in the standing posture, facing roughly as recorded; a silhouette
            # cannot tell front from back, so only headings around that one are tried.
            p0 = self._initial_posture()
            span = math.radians(cfg.initial_heading_range_deg)
            yaws = np.linspace(-span, span, cfg.initial_headings) if cfg.initial_headings > 1 else np.zeros(1)
            if self.config.initial_heading_deg is not None:
                yaws = yaws + wrap_angle(math.radians(self.config.initial_heading_deg) - self._proto_heading[p0])
            fit = self._fit_among(g, area, masks, np.full(yaws.size, p0), yaws)
        else:
            everything = first and self.config.initial_posture == "search"
            fsr = self.prepare_search(g, area, masks, everything)
            local = (fsr, self._search(fsr, cfg.exhaustive or first))
            fit = self._winner(*local)
        searched_all = False
        if self._pending_reps is not None:
            # Second half of a split whole-dictionary pass (representatives scored on the
            # last posture frame).
            fit = self._search_clusters(g, area, masks, fit, self._pending_reps)
            self._pending_reps = None
            searched_all = True
        elif cfg.global_every_s > 0 and (
            self._last_global_t is None or self._now - self._last_global_t >= cfg.global_every_s - 1e-9
        ):
            self._last_global_t = self._now
            reps = self._best_representatives(g, area, masks, fit)
            if cfg.global_split and not (first and cfg.global_initial):
                self._pending_reps = reps
            else:
                fit = self._search_clusters(g, area, masks, fit, reps)
                searched_all = True
        if self._heading_free and cfg.heading_step_deg > 0:
            if searched_all and cfg.heading_sweep_deg > 0:
                # With the whole-dictionary pass: wider turns of the winner, so that a
                # heading that drifted while the posture compensated is put right.
                wide = math.radians(cfg.heading_sweep_deg) * np.array([-1.0, -0.5, 0.5, 1.0])
                turned = self._fit_among(g, area, masks, np.full(5, fit.prototype), np.append(fit.yaw, fit.yaw + wide))
                fit = self._with_margin(g, area, masks, turned, fit)
            steps = np.arange(1, cfg.heading_steps + 1, dtype=np.float64)
            offsets = np.concatenate([[0.0], -steps[::-1], steps])  # 0, -k .. -1, 1 .. k
            yaws = fit.yaw + math.radians(cfg.heading_step_deg) * offsets
            fit = self._fit_among(g, area, masks, np.full(yaws.size, fit.prototype), yaws)
        if cfg.blend_candidates > 0 and local is not None:
            fit = self._blend(g, area, masks, fit, local)
        if cfg.arm_donors > 0 and local is not None:
            fit = self._recombine_bases(g, area, masks, fit, local)
        if cfg.refine_steps_deg and local is not None:
            fit = self._refine_turns(g, area, masks, fit)
        return fit

    def _blend(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], fit: PostureFit, local: LocalSearch
    ) -> PostureFit:
        """`fit` blended towards each of the `blend_candidates` best-scoring other local
        candidates (each at its own yaw) by each of `blend_fractions`, if a blend scores
        higher than `fit` itself (estimator/blend.py)."""
        fsr, result = local
        cfg = self.config.search
        others = [pos for pos in _by_score(result) if int(fsr.candidates[pos]) != fit.prototype][: cfg.blend_candidates]
        if not others:
            return fit
        # The others turned into the winner's frame (its yaw applied on scoring): a
        # candidate's heading relative to the winner's is blended like any joint.
        towards = np.stack(
            [
                turn_root(self.dictionary.rotations[int(fsr.candidates[pos])], float(fsr.yaws[pos]) - fit.yaw)
                for pos in others
            ]
        )
        current = self._fit_rotations(fit)
        rows = np.concatenate([current[None], blended_postures(current, towards, np.array(cfg.blend_fractions))])
        scores, per_cam = self._score_postures(g, area, masks, rows, *self._repeated(fit, len(rows)))
        best = int(np.argmax(scores))  # the first of equals: the winner stays on a tie
        if best == 0:
            return fit
        return self._posture_fit(fit, rows[best], float(scores[best]), per_cam[best])

    def _arm_donors(self, fsr: FrameSearch, result: SearchResult, winner: int) -> np.ndarray:
        """The `arm_donors` best-scoring prototypes of the local search other than `winner`."""
        protos = [int(fsr.candidates[pos]) for pos in _by_score(result)]
        return np.array([p for p in dict.fromkeys(protos) if p != winner][: self.config.search.arm_donors], np.int64)

    def _recombine_bases(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], fit: PostureFit, local: LocalSearch
    ) -> PostureFit:
        """Arm recombination of the winner and of the `arm_bases` - 1 best other local
        candidates (each at its own yaw), and the best of them, scored as one set: a
        runner-up with the right torso and a wrong arm may beat the winner once its arm is
        put right."""
        fsr, result = local
        donors = self._arm_donors(fsr, result, fit.prototype)
        fits = [self._recombine_arms(g, area, masks, fit, donors)]
        bases = donors[: self.config.search.arm_bases - 1].tolist()
        if not bases:
            return fits[0]
        yaw_of = {int(fsr.candidates[pos]): float(fsr.yaws[pos]) for pos in result.scores}
        for p in bases:
            base = PostureFit(prototype=p, yaw=yaw_of[p], score=0.0, camera_scores={}, shifts_px={})
            fits.append(self._recombine_arms(g, area, masks, base, self._arm_donors(fsr, result, p)))
        rows = np.stack([self._fit_rotations(f) for f in fits])
        protos = np.array([f.prototype for f in fits])
        scores, per_cam = self._score_postures(g, area, masks, rows, protos, np.array([f.yaw for f in fits]))
        best = int(np.argmax(scores))  # the winner's on a tie
        return self._posture_fit(fits[best], rows[best], float(scores[best]), per_cam[best])

    def _recombine_arms(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], fit: PostureFit, donors: np.ndarray
    ) -> PostureFit:
        """`fit` with each arm in turn replaced by the donor's that scores best, if any
        scores higher than keeping it (estimator/limbs.py)."""
        if donors.size == 0:
            return fit
        current = self._fit_rotations(fit)
        for chain in self._arm_chains:
            rows = np.concatenate([current[None], with_limb(current, self.dictionary.rotations[donors], chain)])
            scores, per_cam = self._score_postures(g, area, masks, rows, *self._repeated(fit, len(rows)))
            best = int(np.argmax(scores))  # the first of equals: the current arm stays on a tie
            current = rows[best]
        return self._posture_fit(fit, current, float(scores[best]), per_cam[best])

    def _refine_turns(self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], fit: PostureFit) -> PostureFit:
        """`fit` with the joints of `refine_joints` turned, step by step of
        `refine_steps_deg`, wherever that raises the summed score (estimator/limbs.py)."""
        cfg = self.config.search
        current = self._fit_rotations(fit)
        result = fit
        for step in cfg.refine_steps_deg:
            turned = turned_joints(current, self._refine_joints, math.radians(step))
            scores, per_cam = self._score_postures(
                g, area, masks, np.concatenate([current[None], turned]), *self._repeated(fit, 1 + len(turned))
            )
            gains = scores[1:] - scores[0]
            if not (gains > 0).any():
                result = self._posture_fit(fit, current, float(scores[0]), per_cam[0])
                continue
            # Every joint's best turn at once, against the single best turn and no turn.
            rows = np.stack(
                [current, turned[int(np.argmax(gains))], best_turns(current, turned, gains, self._refine_joints)]
            )
            scores, per_cam = self._score_postures(g, area, masks, rows, *self._repeated(fit, len(rows)))
            best = int(np.argmax(scores))
            current = rows[best]
            result = self._posture_fit(fit, current, float(scores[best]), per_cam[best])
        return result

    def _fit_rotations(self, fit: PostureFit) -> np.ndarray:
        """(J, 4) wxyz local rotations of a fit's posture."""
        return self.dictionary.rotations[fit.prototype] if fit.rotations is None else fit.rotations

    @staticmethod
    def _repeated(fit: PostureFit, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n,) copies of the fit's prototype and yaw."""
        return np.full(n, fit.prototype), np.full(n, fit.yaw)

    def _score_postures(
        self,
        g: np.ndarray,
        area: Area,
        masks: dict[str, np.ndarray],
        rows: np.ndarray,
        protos: np.ndarray,
        yaws: np.ndarray,
    ) -> tuple[np.ndarray, dict[int, dict[str, tuple[float, np.ndarray]]]]:
        """Summed scores (n,) of the postures `rows` (n, J, 4) wxyz at G, turned by `yaws`,
        at the hip heights of `protos`, as one set (so that they compare), and the
        per-camera scores and shifts."""
        n = len(rows)
        verts = skin(self._match_mesh, self.body.skeleton, matrix_from_quat_wxyz(rows), np.zeros((n, 3)))
        score, per_cam = self._scorer(g, area, masks, protos, yaws, vertices=verts.astype(np.float32))
        return score(np.arange(n)), per_cam

    def _posture_fit(
        self, fit: PostureFit, rotations: np.ndarray, score: float, per: dict[str, tuple[float, np.ndarray]]
    ) -> PostureFit:
        """`fit` with the posture `rotations` (J, 4) and its scores and best shifts."""
        own = np.array_equal(rotations, self.dictionary.rotations[fit.prototype])
        return PostureFit(
            prototype=fit.prototype,
            yaw=fit.yaw,
            score=score,
            camera_scores={c: v for c, (v, _) in per.items()},
            shifts_px={c: d.astype(np.float64) / self.config.search.matching_scale for c, (_, d) in per.items()},
            rotations=None if own else rotations,
        )

    def _cluster_yaws(self, local: PostureFit, protos: np.ndarray) -> np.ndarray:
        """Yaws that turn `protos` to the heading of the local winner (free heading)."""
        heading = self._proto_heading[local.prototype] + local.yaw
        return wrap_angle(heading - self._proto_heading[protos]) if self._heading_free else np.zeros(protos.size)

    def _best_representatives(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], local: PostureFit
    ) -> np.ndarray:
        """Whole-dictionary pass, first half: one representative per cluster, turned to the
        local winner's heading, scored; the `global_top` best."""
        reps = self._cluster_reps
        rep_score, _ = self._scorer(g, area, masks, reps, self._cluster_yaws(local, reps), self._rep_mesh)
        return reps[np.argsort(-rep_score(np.arange(reps.size)), kind="stable")[: self.config.search.global_top]]

    def _search_clusters(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], local: PostureFit, best_reps: np.ndarray
    ) -> PostureFit:
        """Whole-dictionary pass, second half: the two-level search over the members nearest
        to the best representatives; its winner replaces the local one only when it scores
        higher by `global_margin` when the two are scored together."""
        cfg = self.config.search
        per_cluster = cfg.global_members
        # The best clusters' members, their orthographic joints in one go (one row each).
        groups = [np.flatnonzero(self._cluster_labels == self._cluster_labels[rep]) for rep in best_reps]
        members = np.concatenate(groups)
        ortho_all = self._ortho(g, area, members, self._cluster_yaws(local, members))
        rows = []
        start = 0
        for rep, group in zip(best_reps, groups, strict=True):
            at = int(np.flatnonzero(group == rep)[0])
            part = ortho_all[:, start : start + group.size]
            rows.append(start + nearest_by_d2(part, at, per_cluster))
            start += group.size
        chosen = np.concatenate(rows)
        cands = members[chosen]
        yaws = self._cluster_yaws(local, cands)
        ortho = ortho_all[:, chosen]
        score, per_cam = self._scorer(g, area, masks, cands, yaws)
        fsr = FrameSearch(cands, yaws, d2(ortho, ortho), score, per_cam, cfg.matching_scale)
        found = self._winner(fsr, self._search(fsr, cfg.exhaustive, "cluster"))
        return self._with_margin(g, area, masks, found, local)

    def _with_margin(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], challenger: PostureFit, current: PostureFit
    ) -> PostureFit:
        """`challenger` if it scores higher than `current` by `global_margin` when both are
        scored as one set (so that their scores compare), else `current`."""
        cfg = self.config.search
        if challenger.prototype == current.prototype and challenger.yaw == current.yaw:
            return current
        protos = np.array([challenger.prototype, current.prototype])
        yaws = np.array([challenger.yaw, current.yaw])
        score, per_cam = self._scorer(g, area, masks, protos, yaws)
        both = score(np.arange(2))
        pair = FrameSearch(protos, yaws, np.zeros((0, 0)), score, per_cam, cfg.matching_scale)
        pick = 0 if both[0] > both[1] + cfg.global_margin else 1
        return self._winner(pair, SearchResult(pick, {0: float(both[0]), 1: float(both[1])}))

    def _fit_among(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], protos: np.ndarray, yaws: np.ndarray
    ) -> PostureFit:
        """Score every (prototype, yaw) pair given, as one set, and return the best."""
        score, per_cam = self._scorer(g, area, masks, protos, yaws)
        fsr = FrameSearch(protos, yaws, np.zeros((0, 0)), score, per_cam, self.config.search.matching_scale)
        return self._winner(fsr, exhaustive_search(len(protos), score))

    @staticmethod
    def _winner(fsr: FrameSearch, result: SearchResult) -> PostureFit:
        best = result.best
        per = fsr.per_camera.get(best, {})
        return PostureFit(
            prototype=int(fsr.candidates[best]),
            yaw=float(fsr.yaws[best]),
            score=result.scores[best],
            camera_scores={n: v for n, (v, _) in per.items()},
            shifts_px={n: d.astype(np.float64) / fsr.scale for n, (_, d) in per.items()},
        )

    # ------------------------------------------------------------------ frame
    def update(self, fs: FrameSet) -> Estimate:
        """One frame set in, its estimate out: `finish(fit(observe(fs)))`."""
        return self.finish(self.fit(self.observe(fs)))

    def observe(self, fs: FrameSet) -> Observation:
        """Foreground and tracking of every camera (the per-camera half of a frame,
        `CameraObserver`).

        Touches only the background models and trackers, so the application may observe
        frame t+1 on another thread (or in another process) while `fit` works on frame t
        (app/estimate.py); observations must be fitted in the order they were made."""
        return self.observer.observe(fs)

    def fit(self, obs: Observation) -> FrameFit:
        """Position and posture of an observed frame set (the estimating half of a frame)."""
        fs, masks, states = obs.frame_set, obs.masks, obs.states
        self._small_masks = (masks, obs.matching_masks)
        timings = dict(obs.timings_ms)
        t2 = time.perf_counter()
        dt = 0.0 if self._last_t is None else max(0.0, fs.t - self._last_t)
        self._last_t = fs.t
        self._now = fs.t
        for n, offset in obs.started.items():
            self.offsets[n] = offset
        g, area = self._locate(states, dt)
        t3 = time.perf_counter()
        timings["position"] = (t3 - t2) * 1e3
        tracking = {n: (self._target_px(n, s) if s.active else None) for n, s in states.items()}

        estimated = False
        if g is not None and area is not None:
            if self.posture is None or self._since_init % self.config.posture_every == 0:
                fit = self._estimate_posture(g, area, masks)
                g = self._refine(g, area, states, fit.shifts_px)
                self.posture = fit.prototype
                self.yaw = fit.yaw
                self.rotations = fit.rotations
                self._last_score = (fit.score, fit.camera_scores)
                estimated = True
            self._since_init += 1
            self.position = g
        t4 = time.perf_counter()
        timings["posture"] = (t4 - t3) * 1e3
        return FrameFit(
            frame=fs.frame,
            t=fs.t,
            position=None if self.position is None else self.position.copy(),
            posture_index=self.posture,
            yaw=self.yaw,
            rotations=None if self.rotations is None else self.rotations.copy(),
            posture_estimated=estimated,
            score=self._last_score[0],
            camera_scores=dict(self._last_score[1]),
            area=None if area is None else area.name,
            tracking=tracking,
            timings_ms=timings,
        )

    def finish(self, fit: FrameFit) -> Estimate:
        """Smooth motion and the joints of a fitted frame set.

        Touches only the playback, so the application may finish frame t on another
        thread while frame t+1 is fitted (app/estimate.py); fits must be finished in the
        order they were made."""
        timings = dict(fit.timings_ms)
        t4 = time.perf_counter()
        m = fit.posture_index
        new_vector = self.dictionary.vectors[m] if fit.posture_estimated and m is not None else None
        smoothed_q, play = self.playback.update(fit.t, new_vector)
        t5 = time.perf_counter()
        timings["smoothing"] = (t5 - t4) * 1e3

        rotations = joints = smoothed_joints = None
        if m is not None and fit.position is not None:
            g = fit.position
            local = self.dictionary.rotations[m] if fit.rotations is None else fit.rotations
            rotations = turn_root(local, fit.yaw)
            root = np.array([g[0], self.dictionary.root_height[m], g[2]])
            if fit.rotations is None:
                joints_body = self.dictionary.joints_body[m]
            else:
                _, at_origin = forward_kinematics(
                    self.body.skeleton, matrix_from_quat_wxyz(local[None]), np.zeros((1, 3))
                )
                joints_body = at_origin[0]
            joints = joints_body @ yaw_matrices(fit.yaw).T + root
            seq_root = self.dictionary.sequence_root[min(int(play.playhead), len(self.dictionary.sequence_root) - 1)]
            sroot = np.array([[g[0], seq_root[1], g[2]]])
            smoothed_q = turn_root(smoothed_q, fit.yaw)
            _, sj = forward_kinematics(self.body.skeleton, matrix_from_quat_wxyz(smoothed_q)[None], sroot)
            smoothed_joints = sj[0]
        observed_and_fitted = sum(timings[k] for k in ("foreground", "tracking", "position", "posture"))
        timings["total"] = observed_and_fitted + (time.perf_counter() - t4) * 1e3
        return Estimate(
            frame=fit.frame,
            t=fit.t,
            position=fit.position,
            posture_index=m,
            posture_estimated=fit.posture_estimated,
            score=fit.score,
            camera_scores=fit.camera_scores,
            rotations=rotations,
            joints=joints,
            smoothed_rotations=smoothed_q if m is not None else None,
            smoothed_joints=smoothed_joints,
            playhead=play.playhead if play.playing else None,
            area=fit.area,
            tracking=fit.tracking,
            timings_ms=timings,
        )

    def _refine(
        self, g: np.ndarray, area: Area, states: dict[str, TrackState], shifts: dict[str, np.ndarray]
    ) -> np.ndarray:
        """Move G by the silhouette fit's best shifts and let the trackers learn the
        offset between their corner mean and the body centre."""
        names = [n for n in area.cameras if n in shifts]
        if len(names) < 2:
            return g
        hb = self.body.hb
        corrected = np.array([self.cameras.camera(n).project(g[None])[0] + shifts[n] for n in names])
        try:
            g_new = position_from_pixels(self.cameras, names, corrected, hb)
        except ValueError:
            return g
        gain = self.config.tracking.offset_gain
        for n, px in zip(names, corrected, strict=True):
            if states[n].active:
                self.offsets[n] += gain * (px - self._target_px(n, states[n]))
        return g_new
