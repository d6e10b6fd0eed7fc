"""The performer's phenotype, fitted to her silhouettes (beyond the paper, which
laser-scanned her).

Given posture frames already fitted with a start body (`FitFrame`: the frame's scorer --
her silhouettes, the body centre G, the area -- and the posture won there), the phenotype
sliders are searched one after the other (coordinate descent): each slider's candidate
values are scored together, as one candidate set per frame, by the estimator's own
similarity (the intersection over union: `fit_config`) and shift search
(`FrameScorer.score_set`), the posture held fixed; the value
with the largest sum over the frames wins. A first round steps each slider over [0, 1],
later rounds on finer grids about the best. The application re-estimates the postures
with the fitted body and fits again (app/body_fit.py): the posture estimated alongside.

Candidate bodies are the scorer's own matching mesh, vertex for vertex: each of its
vertices is a fixed barycentric point of the full mesh (`ShapeTransfer`), and the full
mesh of any phenotype has the same vertices (estimator/body.py, `PhenotypeModel`), so
candidates compare without re-decimating.

How sure: each slider is swept over [0, 1] once more with the others at their fitted
values; the values whose mean score over the frames is within two standard errors of the
fitted one's (the per-frame differences) are not told apart by these silhouettes;
`SliderFit.low`/`high` span them. Frames close in time are not independent, so the
application keeps posture frames apart in time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from estimator.body import Body, Phenotype, PhenotypeModel, SkinnedMesh, skin
from estimator.config import EstimatorConfig
from estimator.posture.scoring import FrameScorer, MatchingCameras, PostureFit
from estimator.skeleton import Skeleton, check_shape, matrix_from_quat_wxyz

SLIDERS: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")


@dataclass(frozen=True)
class FitFrame:
    """One observed posture frame: its scorer and the posture fitted there."""

    scorer: FrameScorer
    fit: PostureFit


@dataclass(frozen=True)
class SliderFit:
    """One slider's fitted value and the range [low, high] of its last grid that the
    silhouettes do not tell apart from it."""

    name: str
    value: float
    low: float
    high: float


@dataclass(frozen=True)
class BodyFitResult:
    """The fitted phenotype, each slider's certainty, and the mean similarity per camera
    and frame of the baseline (start) body and of the fitted one (same frames, same
    postures)."""

    phenotype: Phenotype
    sliders: tuple[SliderFit, ...]
    start_score: float
    fitted_score: float
    frames: int

    def summary(self) -> dict[str, object]:
        return {
            "phenotype": asdict(self.phenotype),
            "sliders": {s.name: {"value": s.value, "low": s.low, "high": s.high} for s in self.sliders},
            "start_score": round(self.start_score, 5),
            "fitted_score": round(self.fitted_score, 5),
            "frames": self.frames,
        }


class ShapeTransfer:
    """Maps a full mesh's vertices (V_full, 3) to a decimated mesh's (V, 3): each decimated
    vertex is the barycentric point of the full-mesh triangle nearest it on the reference
    body, so the same map shapes it for any phenotype.

    Args:
        full: the reference body's full mesh (rest posture, body frame).
        target: the mesh to shape (e.g. a search index's matching mesh), made from `full`.
    """

    def __init__(self, full: SkinnedMesh, target: SkinnedMesh, near: int = 8) -> None:
        import trimesh
        from scipy.spatial import cKDTree

        # Candidate triangles of each target vertex: those around its `near` nearest full
        # vertices (the nearest point of the surface lies on one of them for a decimation
        # of this mesh); trimesh's own closest_point would need rtree for the same.
        _, nearest = cKDTree(full.vertices).query(target.vertices, k=near)
        by_vertex: list[list[int]] = [[] for _ in range(full.num_vertices)]
        for f, tri in enumerate(full.faces.tolist()):
            for v in tri:
                by_vertex[v].append(f)
        tris = np.empty(target.num_vertices, np.int64)
        closest = np.empty((target.num_vertices, 3))
        for i, row in enumerate(nearest):
            cand = np.unique(np.concatenate([by_vertex[v] for v in row]))
            pts = trimesh.triangles.closest_point(
                full.vertices[full.faces[cand]], np.repeat(target.vertices[i : i + 1], len(cand), 0)
            )
            k = int(np.argmin(np.linalg.norm(pts - target.vertices[i], axis=1)))
            tris[i], closest[i] = cand[k], pts[k]
        self.corners = full.faces[tris].astype(np.int64)  # (V, 3) full-mesh vertex indices
        self.weights = trimesh.triangles.points_to_barycentric(full.vertices[self.corners], closest)
        self.target = target
        # Decimated vertices lie a little off the surface: keep that offset, so the
        # reference phenotype gives `target` itself.
        self.residual = target.vertices - self._on_surface(full.vertices)

    def _on_surface(self, full_vertices: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.einsum("vk,vkd->vd", self.weights, full_vertices[self.corners])
        return out

    def shaped(self, full_vertices: np.ndarray) -> SkinnedMesh:
        """The target mesh with vertices taken from `full_vertices` (V_full, 3) metres."""
        v = self._on_surface(full_vertices) + self.residual
        return SkinnedMesh(v, self.target.faces, self.target.weights)


@dataclass(frozen=True)
class Candidate:
    """A phenotype's matching mesh at rest, its rig and its standing hip height (m)."""

    phenotype: Phenotype
    mesh: SkinnedMesh
    skeleton: Skeleton
    hb: float


def candidate(model: PhenotypeModel, transfer: ShapeTransfer, phenotype: Phenotype) -> Candidate:
    verts, skeleton = model.geometry(phenotype)
    return Candidate(phenotype, transfer.shaped(verts), skeleton, float(skeleton.rest_offsets[0, 1]))


def fit_config(config: EstimatorConfig) -> EstimatorConfig:
    """The search settings candidates of a body are scored with: the intersection over
    union and no contour term. Eq. 5 (rho_in - rho_out) favours a thinner candidate -- one
    inside her silhouette loses little -- which is harmless among postures of one body but
    would thin the body; the union weighs both ways alike."""
    search = config.search.model_copy(update={"similarity": "iou", "contour_weight": 0.0})
    return config.model_copy(update={"search": search})


def frame_scores(
    frame: FitFrame, candidates: Sequence[Candidate], reference_hb: float, scale: float | None = None
) -> np.ndarray:
    """(B,) summed similarities (`fit_config`) over the area's cameras of each candidate in
    the frame's posture, as one set. Each stands with her root at the fitted posture's hip height
    scaled by her own hip height over `reference_hb` (that of the body the posture was
    fitted with), so a taller body stands taller. `scale`: the matching resolution over
    the cameras' (default: the scorer's; a body's width is a pixel or two at half
    resolution, so the fit draws finer)."""
    fit = frame.fit
    scorer = frame.scorer
    if scale is not None and scale != scorer.cameras.scale:
        scorer = replace(scorer, cameras=MatchingCameras.of(scorer.cameras.cameras, scale), small_masks=None)
    scorer = replace(scorer, config=fit_config(scorer.config))
    rotations = matrix_from_quat_wxyz(scorer.rotations_of(fit))
    root_height = float(scorer.dictionary.root_height[fit.prototype])
    verts = np.empty((len(candidates), candidates[0].mesh.num_vertices, 3), np.float32)
    for i, c in enumerate(candidates):
        posed = skin(c.mesh, c.skeleton, rotations[None], np.zeros((1, 3)))[0]
        posed[:, 1] += root_height * (c.hb / reference_hb - 1.0)
        verts[i] = posed
    b = len(candidates)
    score, _ = scorer.score_set(np.full(b, fit.prototype), np.full(b, fit.yaw), vertices=verts)
    out: np.ndarray = score(np.arange(b))
    return out


def _scores(frames: Sequence[FitFrame], cands: Sequence[Candidate], reference_hb: float, scale: float) -> np.ndarray:
    """(F, B) per frame (mean per camera) and candidate."""
    out = np.empty((len(frames), len(cands)))
    for f, fr in enumerate(frames):
        out[f] = frame_scores(fr, cands, reference_hb, scale) / max(len(fr.scorer.area.cameras), 1)
    return out


def _indistinct(scores: np.ndarray, best: int) -> np.ndarray:
    """(B,) bool: the candidates whose mean score is within two standard errors of the
    best one's (paired over frames)."""
    d = scores[:, best : best + 1] - scores
    se = d.std(axis=0, ddof=1) / np.sqrt(max(len(scores), 1)) if len(scores) > 1 else np.zeros(scores.shape[1])
    out: np.ndarray = d.mean(axis=0) <= 2.0 * se + 1e-12
    return out


def fit_phenotype(
    model: PhenotypeModel,
    reference: Body,
    target: SkinnedMesh,
    frames: Sequence[FitFrame],
    start: Phenotype,
    sliders: Sequence[str] = SLIDERS,
    grids: Sequence[float] = (0.1, 0.025),
    certainty_step: float = 0.05,
    scale: float = 1.0,
    baseline: Phenotype | None = None,
    progress: Callable[[float], None] | None = None,
) -> BodyFitResult:
    """Coordinate descent over `sliders` from `start` (module docstring).

    Args:
        model: the phenotype model.
        reference: the body the frames' postures were fitted with (its full mesh and hip
            height); `target`: the scorer's matching mesh (made from it).
        frames: posture frames, best kept apart in time.
        grids: the step of each round's grid: the first over [0, 1], each later one over
            the previous step either side of the best.
        certainty_step: the grid of the sweep that says how sure each slider is.
        scale: the matching resolution of the fit over the cameras' (`frame_scores`).
        baseline: the phenotype the result's `start_score` is of (default: `start`), on the
            same frames and postures as the fitted one's.
        progress: called with the fraction done.
    """
    if not frames:
        raise ValueError("no posture frames to fit the body to: is anybody on the stage in the footage?")
    unknown = [s for s in sliders if s not in SLIDERS]
    if unknown:
        raise ValueError(f"unknown phenotype sliders {unknown}; choose from {list(SLIDERS)}")
    check_shape("target.vertices", target.vertices, (None, 3))
    transfer = ShapeTransfer(reference.full, target)
    hb = reference.hb
    current = start
    steps = (len(grids) + 1) * len(sliders)
    done = 0

    def sweep(name: str, values: np.ndarray) -> np.ndarray:
        nonlocal done
        cands = [candidate(model, transfer, replace(current, **{name: float(v)})) for v in values]
        scores = _scores(frames, cands, hb, scale)
        done += 1
        if progress is not None:
            progress(done / steps)
        return scores

    for r, step in enumerate(grids):
        for name in sliders:
            now = float(getattr(current, name))
            if r == 0:
                values = np.round(np.arange(0.0, 1.0 + 1e-9, step), 6)
            else:
                lo, hi = max(0.0, now - grids[r - 1]), min(1.0, now + grids[r - 1])
                values = np.unique(np.round(np.concatenate([np.arange(lo, hi + 1e-9, step), [now]]), 6))
            scores = sweep(name, values)
            current = replace(current, **{name: float(values[int(np.argmax(scores.sum(axis=0)))])})
    # How sure: each slider swept over [0, 1] once more, the others at their fitted values.
    fits = []
    for name in sliders:
        now = float(getattr(current, name))
        values = np.unique(np.round(np.concatenate([np.arange(0.0, 1.0 + 1e-9, certainty_step), [now]]), 6))
        scores = sweep(name, values)
        best = int(np.flatnonzero(values == round(now, 6))[0])
        same = _indistinct(scores, best)
        lo = hi = best
        while lo > 0 and same[lo - 1]:
            lo -= 1
        while hi < len(values) - 1 and same[hi + 1]:
            hi += 1
        fits.append(SliderFit(name, now, float(values[lo]), float(values[hi])))
    pair = [candidate(model, transfer, baseline or start), candidate(model, transfer, current)]
    both = _scores(frames, pair, hb, scale).mean(axis=0)
    return BodyFitResult(current, tuple(fits), float(both[0]), float(both[1]), len(frames))
