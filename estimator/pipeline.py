"""One frame set in, one estimate out: the whole method of the paper in one object.

Per frame (`Pipeline.update`):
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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from estimator.body import Body, skin
from estimator.camera import Area, CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.position import AreaSelector, position_from_pixels
from estimator.render import make_renderer
from estimator.render.projection import project_scaled
from estimator.search import (
    SearchResult,
    d2,
    exhaustive_search,
    orthographic_joints,
    select_candidates,
    successor_table,
    two_level_search,
)
from estimator.silhouette import BackgroundModel
from estimator.similarity import best_shift_scores
from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz, posture_vectors
from estimator.smoothing import RetimedPlayback
from estimator.tracking import TargetTracker, TrackState, largest_component

log = logging.getLogger(__name__)


def prototype_vertices(body: Body, dictionary: PostureDictionary, batch: int = 64) -> np.ndarray:
    """(P, V, 3) float32 metres: the matching mesh posed in every prototype, root at the
    origin (body frame). Precomputed once so that no skinning happens per frame."""
    P = dictionary.num_prototypes
    out = np.empty((P, body.match.num_vertices, 3), np.float32)
    for a in range(0, P, batch):
        R = matrix_from_quat_wxyz(dictionary.rotations[a : a + batch])
        out[a : a + batch] = skin(body.match, body.skeleton, R, np.zeros((R.shape[0], 3)))
    return out


@dataclass(frozen=True)
class FrameSearch:
    """One frame's search problem: candidate prototype indices (sorted by d2), their
    pairwise d2, and `score(positions) -> similarities`; per_camera collects, for every
    scored position, camera -> (score, best shift in matching pixels)."""

    candidates: np.ndarray
    pairwise_d2: np.ndarray
    score: Callable[[np.ndarray], np.ndarray]
    per_camera: dict[int, dict[str, tuple[float, np.ndarray]]]
    scale: float


class Pipeline:
    """Stateful estimator: `update(frame_set) -> Estimate`, `reset()`.

    Args:
        body: the subject's body.
        dictionary: her posture dictionary (same rig as the body).
        cameras: calibrated cameras with areas.
        config: algorithm parameters.
        backgrounds: camera name -> (H, W) or (N, H, W) grey empty-stage images.
    """

    def __init__(
        self,
        body: Body,
        dictionary: PostureDictionary,
        cameras: CameraSet,
        config: EstimatorConfig,
        backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    ) -> None:
        if tuple(dictionary.joint_names) != tuple(body.skeleton.names):
            raise ValueError("the dictionary was built for another rig than the body's; rebuild it with this body")
        missing = [c for c in cameras.names if c not in backgrounds]
        if missing:
            raise ValueError(f"no background images for cameras {missing}")
        self.body = body
        self.dictionary = dictionary
        self.cameras = cameras
        self.config = config
        self.proto_vertices = prototype_vertices(body, dictionary)
        self.renderer = make_renderer(config.renderer, body.match.faces)
        seq_R = matrix_from_quat_wxyz(dictionary.sequence_rotations)
        idx = body.skeleton.indices(dictionary.posture_joints)
        self.playback = RetimedPlayback(
            dictionary.sequence_rotations, posture_vectors(seq_R, idx), dictionary.frame_time, config.smoothing
        )
        self.areas = AreaSelector(cameras)
        self.backgrounds = {n: BackgroundModel(backgrounds[n], config.silhouette) for n in cameras.names}
        self.trackers = {n: TargetTracker(config.tracking) for n in cameras.names}
        self._posture_joint_idx = idx
        horizon = round(config.search.successor_s / dictionary.frame_time)
        self._successors = successor_table(
            dictionary.sequence_labels,
            dictionary.sequence_file,
            horizon,
            config.search.max_successors,
            dictionary.num_prototypes,
        )
        self.reset()

    def reset(self) -> None:
        for bg in self.backgrounds.values():
            bg.reset()
        for tr in self.trackers.values():
            tr.reset()
        self.areas.reset()
        self.playback.reset()
        self.offsets = {n: np.zeros(2) for n in self.cameras.names}
        self.position: np.ndarray | None = None
        self.posture: int | None = None
        self._since_init = 0
        self._last_t: float | None = None
        self._last_score: tuple[float | None, dict[str, float]] = (None, {})

    # ------------------------------------------------------------------ stages
    def _track(self, fs: FrameSet, masks: dict[str, np.ndarray]) -> dict[str, TrackState]:
        states = {}
        for name, tracker in self.trackers.items():
            img, fg = fs.images[name], masks[name]
            state = tracker.update(img, fg)
            if not state.active:
                comp, area = largest_component(fg)
                if area >= self.config.tracking.min_silhouette_px and tracker.start(img, comp):
                    state = tracker.update(img, fg)  # zero motion: reports the seeded points
                    if state.active and state.position_px is not None:
                        ys, xs = np.nonzero(comp)
                        self.offsets[name] = np.array([xs.mean(), ys.mean()]) - state.position_px
            states[name] = state
        return states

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
        try:
            g = position_from_pixels(
                self.cameras, list(area.cameras), np.array([self._target_px(n, states[n]) for n in area.cameras]), hb
            )
        except ValueError as exc:
            log.debug("no position: %s", exc)
            return None, None
        g_old = None
        if previous_area is not None and previous_area is not area and set(previous_area.cameras) <= usable:
            try:
                g_old = position_from_pixels(
                    self.cameras,
                    list(previous_area.cameras),
                    np.array([self._target_px(n, states[n]) for n in previous_area.cameras]),
                    hb,
                )
            except ValueError:
                g_old = None
        return self.areas.smooth(area, g, g_old, dt), area

    def _initial_posture(self) -> int:
        return int(self.dictionary.sequence_labels[0])

    def prepare_search(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray], everything: bool = False
    ) -> FrameSearch:
        """Candidates for this frame and the function that scores them (renders their
        silhouettes at G in the area's cameras and matches them with shifts). With
        `everything`, every prototype is a candidate (initial search)."""
        cfg = self.config.search
        s = cfg.matching_scale
        cams = [self.cameras.camera(n) for n in area.cameras]
        depth = [float(np.linalg.norm(g - c.center_world)) for c in cams]
        ortho = orthographic_joints(self.dictionary.joints_body[:, self._posture_joint_idx], cams, depth, s)
        prev = self.posture if self.posture is not None else self._initial_posture()
        if everything:
            cands = np.arange(self.dictionary.num_prototypes)
            pd2 = np.zeros((0, 0))
        else:
            d1_max = math.radians(cfg.d1_max_deg)
            cands, pd2 = select_candidates(self.dictionary.vectors, ortho, prev, d1_max, cfg.n_candidates)
            extra = np.setdiff1d(self._successors[prev], cands)
            if extra.size:
                # What followed the last posture in her recordings: fast changes (an arm
                # coming down, a bow) that the d2-nearest n would reach only over many frames.
                cands = np.concatenate([cands, extra])
                pd2 = d2(ortho[:, cands], ortho[:, cands])
        offset = np.zeros((len(cands), 1, 3), np.float32)
        offset[:, 0, 0] = g[0]
        offset[:, 0, 1] = self.dictionary.root_height[cands]
        offset[:, 0, 2] = g[2]
        verts = self.proto_vertices[cands] + offset

        views = []
        for cam in cams:
            px = project_scaled(verts, cam, s)
            W, H = round(cam.size_wh[0] * s), round(cam.size_wh[1] * s)
            ok = np.isfinite(px).all(axis=-1)
            lo = np.floor(np.nanmin(px[ok], axis=0)) - cfg.shift_px - 1
            hi = np.ceil(np.nanmax(px[ok], axis=0)) + cfg.shift_px + 1
            x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
            x1, y1 = int(min(hi[0], W - 1)), int(min(hi[1], H - 1))
            if x1 <= x0 or y1 <= y0:
                continue  # the body is outside this view
            roi = (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
            fg = masks[cam.name].astype(np.float32)
            small = cv2.resize(fg, (W, H), interpolation=cv2.INTER_AREA) > 0.5
            views.append((cam, roi, small[y0 : y1 + 1, x0 : x1 + 1]))
        per_cam: dict[int, dict[str, tuple[float, np.ndarray]]] = {}

        def score(idx: np.ndarray) -> np.ndarray:
            total = np.zeros(len(idx))
            for cam, roi, obs in views:
                masks_c = self.renderer.render(verts[idx], cam, s, roi)
                sc, sh = best_shift_scores(masks_c, obs, cfg.shift_px)
                total += sc
                for i, v, d in zip(idx, sc, sh, strict=True):
                    per_cam.setdefault(int(i), {})[cam.name] = (float(v), d)
            return total

        return FrameSearch(cands, pd2, score, per_cam, s)

    def _estimate_posture(
        self, g: np.ndarray, area: Area, masks: dict[str, np.ndarray]
    ) -> tuple[int, float, dict[str, float], dict[str, np.ndarray]]:
        """Best prototype at G, its total and per-camera scores, and the best shift (dx, dy)
        in camera pixels per camera."""
        cfg = self.config.search
        initial = self.posture is None and self.config.initial_posture == "search"
        fsr = self.prepare_search(g, area, masks, everything=initial)
        if cfg.exhaustive or initial:
            result: SearchResult = exhaustive_search(len(fsr.candidates), fsr.score)
        else:
            result = two_level_search(len(fsr.candidates), fsr.pairwise_d2, fsr.score, cfg.tree_step, cfg.tree_top)
        return self._winner(fsr, result)

    @staticmethod
    def _winner(fsr: FrameSearch, result: SearchResult) -> tuple[int, float, dict[str, float], dict[str, np.ndarray]]:
        best = result.best
        per = fsr.per_camera.get(best, {})
        cam_scores = {n: v for n, (v, _) in per.items()}
        shifts = {n: d.astype(np.float64) / fsr.scale for n, (_, d) in per.items()}
        return int(fsr.candidates[best]), result.scores[best], cam_scores, shifts

    # ------------------------------------------------------------------ frame
    def update(self, fs: FrameSet) -> Estimate:
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        dt = 0.0 if self._last_t is None else max(0.0, fs.t - self._last_t)
        self._last_t = fs.t
        for n in self.cameras.names:
            if n not in fs.images:
                raise ValueError(f"frame {fs.frame}: no image from camera {n}")
        masks = {n: self.backgrounds[n].update(fs.images[n]) for n in self.cameras.names}
        t1 = time.perf_counter()
        timings["foreground"] = (t1 - t0) * 1e3
        states = self._track(fs, masks)
        t2 = time.perf_counter()
        timings["tracking"] = (t2 - t1) * 1e3
        g, area = self._locate(states, dt)
        t3 = time.perf_counter()
        timings["position"] = (t3 - t2) * 1e3
        tracking = {n: (self._target_px(n, s) if s.active else None) for n, s in states.items()}

        estimated = False
        new_vector = None
        if g is not None and area is not None:
            if self.posture is None or self._since_init % self.config.posture_every == 0:
                m, total, cam_scores, shifts = self._estimate_posture(g, area, masks)
                g = self._refine(g, area, states, shifts)
                self.posture = m
                self._last_score = (total, cam_scores)
                estimated = True
                new_vector = self.dictionary.vectors[m]
            self._since_init += 1
            self.position = g
        t4 = time.perf_counter()
        timings["posture"] = (t4 - t3) * 1e3

        smoothed_q, play = self.playback.update(fs.t, new_vector)
        t5 = time.perf_counter()
        timings["smoothing"] = (t5 - t4) * 1e3

        rotations = joints = smoothed_joints = None
        if self.posture is not None and self.position is not None:
            m = self.posture
            rotations = self.dictionary.rotations[m]
            root = np.array([self.position[0], self.dictionary.root_height[m], self.position[2]])
            joints = self.dictionary.joints_body[m] + root
            seq_root = self.dictionary.sequence_root[min(int(play.playhead), len(self.dictionary.sequence_root) - 1)]
            sroot = np.array([[self.position[0], seq_root[1], self.position[2]]])
            _, sj = forward_kinematics(self.body.skeleton, matrix_from_quat_wxyz(smoothed_q)[None], sroot)
            smoothed_joints = sj[0]
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return Estimate(
            frame=fs.frame,
            t=fs.t,
            position=None if self.position is None else self.position.copy(),
            posture_index=self.posture,
            posture_estimated=estimated,
            score=self._last_score[0],
            camera_scores=dict(self._last_score[1]),
            rotations=rotations,
            joints=joints,
            smoothed_rotations=smoothed_q if self.posture is not None else None,
            smoothed_joints=smoothed_joints,
            playhead=play.playhead if play.playing else None,
            area=None if area is None else area.name,
            tracking=tracking,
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
