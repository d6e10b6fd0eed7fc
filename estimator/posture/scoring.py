"""Scoring candidate postures against one frame's silhouettes (paper 4, 4.1).

A `FrameScorer` is bound to one frame: the body centre G, the camera area and the
observed foreground masks. Every step of the posture fit (estimator/posture/fit.py,
estimator/posture/beyond.py) scores its candidates through it: `score_set` renders a set of
(prototype, yaw) candidates (or given body-frame meshes) at G in the area's cameras and
scores them with shifts, all against the same windows R, so that scores within one set
compare; winners of different sets are scored again together (`fit_among`, `with_margin`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from estimator.body import skin
from estimator.camera import Area, Camera, CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.heading import turn_about_vertical, yaw_matrices
from estimator.observer import matching_size_wh
from estimator.posture.contour import observed_contour_distance
from estimator.posture.index import MatchingMesh, SearchIndex
from estimator.posture.render.fused import FusedScorer, FusedViews, LimbFaces, pack_camera, project_points
from estimator.posture.render.fused import supports as fused_supports
from estimator.posture.render.projection import project_scaled
from estimator.posture.search import SearchResult, exhaustive_search, orthographic_joints
from estimator.posture.similarity import best_shift_scores
from estimator.silhouette import downscale_mask
from estimator.skeleton import Skeleton, matrix_from_quat_wxyz

#: x and z signs of the corners of a box about G: the four low corners, then the high ones.
_BOX_XZ_SIGNS = np.array([[sx, sz] for _ in range(2) for sx in (-1.0, 1.0) for sz in (-1.0, 1.0)])

#: (camera, region R (x, y, w, h) at the matching resolution, observed silhouette in R)
View = tuple[Camera, tuple[int, int, int, int], np.ndarray]

#: Candidate position -> camera name -> (score, best shift (dx, dy) in matching pixels).
PerCamera = dict[int, dict[str, tuple[float, np.ndarray]]]

#: Scores the candidates at the given positions (B,) of a set: (B,) summed similarities.
ScoreFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PostureFit:
    """The winner of one frame's search (or of a step after it).

    Attributes:
        prototype: the dictionary prototype (with `rotations`, the one whose root height
            and yaw the posture has).
        yaw: radians about +Y applied to the prototype's root.
        score: summed similarity over the area's cameras.
        camera_scores: camera name -> its similarity.
        shifts_px: camera name -> (2,) camera pixels (dx, dy) of the best shift.
        rotations: (J, 4) wxyz local rotations where they are not the prototype's own
            (blending, arm recombination), else None.
    """

    prototype: int
    yaw: float
    score: float
    camera_scores: dict[str, float]
    shifts_px: dict[str, np.ndarray]
    rotations: np.ndarray | None = None


@dataclass(frozen=True)
class FrameSearch:
    """One frame's search problem: candidate prototype indices (sorted by d2), the yaw
    (radians) each is turned by, their pairwise d2, and `score(positions) -> similarities`;
    per_camera collects, for every scored position, camera -> (score, best shift in
    matching pixels); scale: matching resolution / camera resolution."""

    candidates: np.ndarray
    yaws: np.ndarray
    pairwise_d2: np.ndarray
    score: ScoreFn
    per_camera: PerCamera
    scale: float


#: One frame's local search and its outcome (the candidates the steps beyond the dictionary draw on).
LocalSearch = tuple[FrameSearch, SearchResult]


def winner(fsr: FrameSearch, result: SearchResult) -> PostureFit:
    """The fit of the search's best candidate."""
    best = result.best
    per = fsr.per_camera.get(best, {})
    return PostureFit(
        prototype=int(fsr.candidates[best]),
        yaw=float(fsr.yaws[best]),
        score=result.scores[best],
        camera_scores={n: v for n, (v, _) in per.items()},
        shifts_px={n: d.astype(np.float64) / fsr.scale for n, (_, d) in per.items()},
    )


def by_score(result: SearchResult) -> list[int]:
    """The scored candidate positions, best first."""
    return sorted(result.scores, key=lambda pos: -result.scores[pos])


@dataclass(frozen=True)
class MatchingCameras:
    """The cameras at the matching resolution: each packed once for the fused scorer
    (None where it does not support the camera's model)."""

    cameras: CameraSet
    scale: float
    packs: dict[str, np.ndarray | None]

    @staticmethod
    def of(cameras: CameraSet, scale: float) -> MatchingCameras:
        packs = {c.name: pack_camera(c, scale) if fused_supports(c) else None for c in cameras.cameras}
        return MatchingCameras(cameras, scale, packs)


@dataclass(eq=False)
class FrameScorer:
    """Scores candidate postures against one frame's silhouettes at G in an area.

    Attributes:
        index: the search index of the body and dictionary.
        dictionary: the posture dictionary the index was built from.
        skeleton: the body's rig (to skin postures that are no prototype).
        cameras: the cameras at the matching resolution.
        config: algorithm parameters (`search`).
        g: (3,) metres, world, the body centre G.
        area: the camera area she is in.
        masks: camera name -> (H, W) bool foreground at full resolution.
        small_masks: the same at the matching resolution (`Observation.matching_masks`);
            None: made from `masks` when first needed (`matching_masks`).
        scored: None, or a set that collects every prototype scored as itself (studies).
    """

    index: SearchIndex
    dictionary: PostureDictionary
    skeleton: Skeleton
    cameras: MatchingCameras
    config: EstimatorConfig
    g: np.ndarray
    area: Area
    masks: dict[str, np.ndarray]
    small_masks: dict[str, np.ndarray] | None = None
    scored: set[int] | None = None
    _contours: dict[str, np.ndarray] | None = field(default=None, init=False, repr=False)
    #: The observations packed for the fused scorer, per set of windows R: the steps after
    #: the search score many small sets, some of them in windows an earlier set had.
    _packed: dict[tuple[tuple[str, tuple[int, int, int, int]], ...], FusedViews] = field(
        default_factory=dict, init=False, repr=False
    )

    # ------------------------------------------------------------------ observed
    def matching_masks(self) -> dict[str, np.ndarray]:
        """The frame's foreground masks at the matching resolution: made by `observe`, or
        here for masks that did not come from it (benchmarks and tests that score directly)."""
        if self.small_masks is None:
            s = self.cameras.scale
            small = {}
            for n, fg in self.masks.items():
                x, y, w, h = cv2.boundingRect(np.ascontiguousarray(fg, dtype=bool).view(np.uint8))
                box = (x, y, x + w, y + h) if w else None
                small[n] = downscale_mask(fg, matching_size_wh(self.cameras.cameras.camera(n), s), box)
            self.small_masks = small
        return self.small_masks

    def observed_contours(self) -> dict[str, np.ndarray]:
        """Per camera, the distance of each matching pixel to the observed outline, for the
        contour term (estimator/posture/contour.py; once per frame)."""
        if self._contours is None:
            tau = self.config.search.contour_px
            self._contours = {n: observed_contour_distance(m, tau) for n, m in self.matching_masks().items()}
        return self._contours

    def views(self, protos: np.ndarray, vertices: np.ndarray | None = None) -> list[View]:
        """Per camera of the area that sees the body: (camera, region R at the matching
        resolution, observed silhouette in R). R is the image of the upright cylinder about
        G that holds every prototype of the set (precomputed radius and height range; or
        every mesh of `vertices`, body frame, rooted at `protos`' hip heights), plus the
        shifts. rho_out depends on R, so scores compare only within one set."""
        cfg = self.config.search
        s = self.cameras.scale
        g = self.g
        small = self.matching_masks()
        heights = self.dictionary.root_height[protos]
        if vertices is None:
            r = self.index.proto_radius[protos].max()
            y_lo = (heights + self.index.proto_y_range[protos, 0]).min()
            y_hi = (heights + self.index.proto_y_range[protos, 1]).max()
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
        for n in self.area.cameras:
            if n not in small:
                continue  # no silhouette from this camera this frame (a worker restarting)
            cam = self.cameras.cameras.camera(n)
            pack = self.cameras.packs[n]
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

    # ------------------------------------------------------------------ scoring
    def root_offsets(self, protos: np.ndarray) -> np.ndarray:
        """(B, 3) metres: where each prototype's root goes (G's x and z, its own hip height)."""
        out = np.empty((len(protos), 3))
        out[:, 0] = self.g[0]
        out[:, 1] = self.dictionary.root_height[protos]
        out[:, 2] = self.g[2]
        return out

    def posed_vertices(self, protos: np.ndarray, yaws: np.ndarray, verts: np.ndarray) -> np.ndarray:
        """(B, V, 3) float32 metres, world: body-frame meshes `verts` (B, V, 3) turned by
        `yaws` and placed at G, each root at its prototype's hip height."""
        if np.any(yaws != 0.0):
            verts = np.einsum("nab,nvb->nva", yaw_matrices(yaws).astype(np.float32), verts)
        return verts + self.root_offsets(protos)[:, None].astype(np.float32)

    def score_set(
        self,
        protos: np.ndarray,
        yaws: np.ndarray,
        mesh: MatchingMesh | None = None,
        vertices: np.ndarray | None = None,
        limb: LimbFaces | None = None,
    ) -> tuple[ScoreFn, PerCamera]:
        """`score(positions) -> summed similarities` over the set (protos, yaws) posed at G,
        drawn with `mesh` (default: the matching mesh), and the dict it fills with
        per-camera scores and best shifts. `vertices` (B, V, 3) float32, body frame: the
        matching mesh in postures that are no prototype (blends, arm recombinations), one
        per entry of `protos`, which then give only the hip heights. `limb`: where those
        meshes differ only in that limb's faces (`FusedScorer.score`)."""
        cfg = self.config.search
        s = self.cameras.scale
        if self.scored is not None and vertices is None:
            self.scored.update(int(p) for p in protos)
        mesh = self.index.mesh if mesh is None else mesh
        if limb is not None and (mesh is not self.index.mesh or vertices is None):
            raise ValueError("score_set: a limb's faces split the matching mesh's vertices given per posture")
        views = self.views(protos, vertices)
        per_cam: PerCamera = {}
        fused = mesh.fused if all(fused_supports(cam) for cam, _, _ in views) else None
        if fused is not None and vertices is not None:
            fused = fused.posed_as(vertices)
        contours: list[np.ndarray] | None = None
        if cfg.contour_weight > 0:
            distances = self.observed_contours()
            contours = [distances[cam.name][y : y + h, x : x + w] for cam, (x, y, w, h), _ in views]
        if fused is not None and views:
            key = tuple((cam.name, roi) for cam, roi, _ in views)
            packed = self._packed.get(key)
            if packed is None:
                packed = self._packed[key] = FusedScorer.views(
                    [v[0] for v in views],
                    s,
                    [v[1] for v in views],
                    [v[2] for v in views],
                    cfg.shift_px,
                    [self.cameras.packs[v[0].name] for v in views],
                    cfg.similarity,
                    None if contours is None else (contours, cfg.contour_px, cfg.contour_weight),
                )
            offsets = self.root_offsets(protos)
            scorer = fused

            def score_fused(idx: np.ndarray) -> np.ndarray:
                rows = idx if vertices is not None else protos[idx]
                sc, sh = scorer.score(packed, rows, yaws[idx], offsets[idx], limb)
                for k, (i, row) in enumerate(zip(idx.tolist(), sc.tolist(), strict=True)):
                    per_cam[i] = {n: (row[c], sh[k, c]) for c, n in enumerate(packed.names)}
                return sc.sum(axis=1)

            return score_fused, per_cam

        verts = self.posed_vertices(protos, yaws, mesh.proto_vertices[protos] if vertices is None else vertices)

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

    def score_postures(
        self, rows: np.ndarray, protos: np.ndarray, yaws: np.ndarray, arm: int | None = None
    ) -> tuple[np.ndarray, PerCamera]:
        """Summed scores (n,) of the postures `rows` (n, J, 4) wxyz at G, turned by `yaws`,
        at the hip heights of `protos`, as one set (so that they compare), and the
        per-camera scores and shifts. `arm`: where the rows differ only in that arm
        (`SearchIndex.arm_chains`), at one prototype and yaw: the rest of the body is then
        drawn once (the same scores, less work)."""
        n = len(rows)
        limb = None
        if arm is not None:
            chain = self.index.arm_chains[arm]
            others = np.delete(rows, chain, axis=1)
            if np.any(others != others[:1]):  # one yaw and hip height: FusedScorer.score checks
                raise ValueError(f"score_postures: rows that differ beyond arm {arm}'s joints {chain.tolist()}")
            limb = self.index.arm_faces[arm]
        verts = skin(self.index.match_mesh, self.skeleton, matrix_from_quat_wxyz(rows), np.zeros((n, 3)))
        score, per_cam = self.score_set(protos, yaws, vertices=verts.astype(np.float32), limb=limb)
        return score(np.arange(n)), per_cam

    def ortho(self, protos: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """(C, B, N_b, 2) pixels: posture joints of `protos`, turned by `yaws`, projected
        orthographically into the area's cameras at G's distance (for d2)."""
        joints = self.dictionary.joints_body[protos][:, self.index.posture_joints]
        if np.any(yaws != 0.0):
            joints = turn_about_vertical(joints, yaws)
        cams = [self.cameras.cameras.camera(n) for n in self.area.cameras]
        depth = [float(np.linalg.norm(self.g - c.center_world)) for c in cams]
        return orthographic_joints(joints, cams, depth, self.cameras.scale)

    # ------------------------------------------------------------------ fits
    def rotations_of(self, fit: PostureFit) -> np.ndarray:
        """(J, 4) wxyz local rotations of a fit's posture."""
        return self.dictionary.rotations[fit.prototype] if fit.rotations is None else fit.rotations

    def refit(
        self, fit: PostureFit, rotations: np.ndarray, score: float, per: dict[str, tuple[float, np.ndarray]]
    ) -> PostureFit:
        """`fit` with the posture `rotations` (J, 4) and its scores and best shifts."""
        own = np.array_equal(rotations, self.dictionary.rotations[fit.prototype])
        return PostureFit(
            prototype=fit.prototype,
            yaw=fit.yaw,
            score=score,
            camera_scores={c: v for c, (v, _) in per.items()},
            shifts_px={c: d.astype(np.float64) / self.cameras.scale for c, (_, d) in per.items()},
            rotations=None if own else rotations,
        )

    def fit_among(self, protos: np.ndarray, yaws: np.ndarray) -> PostureFit:
        """Score every (prototype, yaw) pair given, as one set, and return the best."""
        score, per_cam = self.score_set(protos, yaws)
        fsr = FrameSearch(protos, yaws, np.zeros((0, 0)), score, per_cam, self.cameras.scale)
        return winner(fsr, exhaustive_search(len(protos), score))

    def with_margin(self, challenger: PostureFit, current: PostureFit, margin: float) -> PostureFit:
        """`challenger` if it scores higher than `current` by `margin` when both are scored
        as one set (so that their scores compare), else `current`."""
        if challenger.prototype == current.prototype and challenger.yaw == current.yaw:
            return current
        protos = np.array([challenger.prototype, current.prototype])
        yaws = np.array([challenger.yaw, current.yaw])
        score, per_cam = self.score_set(protos, yaws)
        both = score(np.arange(2))
        pair = FrameSearch(protos, yaws, np.zeros((0, 0)), score, per_cam, self.cameras.scale)
        pick = 0 if both[0] > both[1] + margin else 1
        return winner(pair, SearchResult(pick, {0: float(both[0]), 1: float(both[1])}))
