"""The posture fit of one posture frame (paper 4, 4.2, 4.3, and beyond the paper).

`PostureFitter.estimate(scorer, previous, now)` runs the steps in order, each a public
function over the frame's `FrameScorer`:

1. the start (`initial_fit`: the standing posture at the headings around the show's start
   heading, paper 4.3), or the local search (`local_search`: candidates near the last
   posture by d1, sorted by d2, plus what followed it in her recordings, searched with the
   two-level tree, paper 4 and 4.2);
2. now and then the whole-dictionary pass (`best_representatives`, then `search_clusters`,
   possibly split over two posture frames), so that a lost track recovers;
3. the heading around the winner (`refine_heading`);
4. the steps beyond the dictionary (estimator/posture/beyond.py), their arms started from
   the last posture's between their full searches.

The fitter keeps only the schedules of the whole-dictionary pass and of the full searches
beyond the dictionary; the last posture is the caller's (`previous`).
"""

from __future__ import annotations

import math

import numpy as np

from estimator.config import EstimatorConfig
from estimator.posture import beyond
from estimator.posture.scoring import FrameScorer, FrameSearch, LocalSearch, PostureFit, winner
from estimator.posture.search import (
    SearchResult,
    d2,
    exhaustive_search,
    near_postures,
    nearest_by_d2,
    two_level_search,
)
from estimator.skeleton import wrap_angle


def tree_search(fsr: FrameSearch, config: EstimatorConfig, exhaustive: bool = False) -> SearchResult:
    """The two-level tree over `fsr` (paper 4.2), or every candidate with `exhaustive`."""
    cfg = config.search
    if exhaustive:
        return exhaustive_search(len(fsr.candidates), fsr.score)
    return two_level_search(len(fsr.candidates), fsr.pairwise_d2, fsr.score, cfg.tree_step, cfg.tree_top)


def local_candidates(scorer: FrameScorer, previous: PostureFit | None, everything: bool = False) -> FrameSearch:
    """Candidates for this frame and the function that scores them: the prototypes within
    d1 of the last posture, the n nearest by d2, plus what followed the last posture in her
    recordings (paper 4). With `everything`, every prototype is a candidate at its recorded
    heading (the initial search)."""
    cfg = scorer.config.search
    index, dictionary = scorer.index, scorer.dictionary
    prev = previous.prototype if previous is not None else index.initial_prototype
    last_yaw = previous.yaw if previous is not None else 0.0
    P = dictionary.num_prototypes
    # Near the last posture, every prototype is turned by the same yaw as the last
    # one, so the headings they differ by in the recordings (a turn) are kept.
    heading_free = scorer.config.heading.mode == "free"
    yaw_all = np.full(P, last_yaw if heading_free and not everything else 0.0)
    if everything:
        cands = np.arange(P)
        pd2 = np.zeros((0, 0))
        yaws = yaw_all
    else:
        near = near_postures(dictionary.vectors, prev, math.radians(cfg.d1_max_deg))
        # What followed the last posture in her recordings: fast changes (an arm coming
        # down, a bow) that the d2-nearest n would reach only over many frames.
        # Set operations as boolean look-ups (numpy's setdiff1d and isin sort, and cost
        # more than the rest of the selection on these small arrays).
        succ = index.successors[prev]
        in_near = np.zeros(P, bool)
        in_near[near] = True
        pool = np.concatenate([near, np.unique(succ[~in_near[succ]])])
        ortho = scorer.ortho(pool, yaw_all[pool])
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
    score, per_cam = scorer.score_set(cands, yaws)
    return FrameSearch(cands, np.asarray(yaws, np.float64), pd2, score, per_cam, scorer.cameras.scale)


def local_search(scorer: FrameScorer, previous: PostureFit | None, everything: bool = False) -> LocalSearch:
    """The local candidates and the tree search over them (every candidate on the first
    posture frame, or with `search.exhaustive`)."""
    fsr = local_candidates(scorer, previous, everything)
    return fsr, tree_search(fsr, scorer.config, scorer.config.search.exhaustive or previous is None)


def initial_fit(scorer: FrameScorer) -> PostureFit:
    """The first posture: she starts in the standing posture, facing roughly as recorded; a
    silhouette cannot tell front from back, so only headings around that one are tried
    (paper 4.3), centred on the show's start heading where one is given."""
    config, index = scorer.config, scorer.index
    p0 = index.initial_prototype
    span = math.radians(config.heading.initial_range_deg)
    n = config.heading.initial_headings
    yaws = np.linspace(-span, span, n) if n > 1 else np.zeros(1)
    if config.initial_heading_deg is not None:
        yaws = yaws + wrap_angle(math.radians(config.initial_heading_deg) - index.proto_heading[p0])
    return scorer.fit_among(np.full(yaws.size, p0), yaws)


def cluster_yaws(scorer: FrameScorer, local: PostureFit, protos: np.ndarray) -> np.ndarray:
    """Yaws that turn `protos` to the heading of the local winner (free heading)."""
    heading = scorer.index.proto_heading
    if scorer.config.heading.mode != "free":
        return np.zeros(protos.size)
    return wrap_angle(heading[local.prototype] + local.yaw - heading[protos])


def best_representatives(scorer: FrameScorer, local: PostureFit) -> np.ndarray:
    """Whole-dictionary pass, first half: one representative per cluster, turned to the
    local winner's heading, scored; the `global_pass.top` best."""
    reps = scorer.index.cluster_reps
    rep_score, _ = scorer.score_set(reps, cluster_yaws(scorer, local, reps), scorer.index.rep_mesh)
    return reps[np.argsort(-rep_score(np.arange(reps.size)), kind="stable")[: scorer.config.global_pass.top]]


def search_clusters(scorer: FrameScorer, local: PostureFit, best_reps: np.ndarray) -> PostureFit:
    """Whole-dictionary pass, second half: the two-level search over the members nearest
    to the best representatives; its winner replaces the local one only when it scores
    higher by `global_pass.margin` when the two are scored together."""
    config = scorer.config
    labels = scorer.index.cluster_labels
    per_cluster = config.global_pass.members
    # The best clusters' members, their orthographic joints in one go (one row each).
    groups = [np.flatnonzero(labels == labels[rep]) for rep in best_reps]
    members = np.concatenate(groups)
    ortho_all = scorer.ortho(members, cluster_yaws(scorer, local, members))
    rows = []
    start = 0
    for rep, group in zip(best_reps, groups, strict=True):
        at = int(np.flatnonzero(group == rep)[0])
        part = ortho_all[:, start : start + group.size]
        rows.append(start + nearest_by_d2(part, at, per_cluster))
        start += group.size
    chosen = np.concatenate(rows)
    cands = members[chosen]
    yaws = cluster_yaws(scorer, local, cands)
    ortho = ortho_all[:, chosen]
    score, per_cam = scorer.score_set(cands, yaws)
    fsr = FrameSearch(cands, yaws, d2(ortho, ortho), score, per_cam, scorer.cameras.scale)
    found = winner(fsr, tree_search(fsr, config, config.search.exhaustive))
    return scorer.with_margin(found, local, config.global_pass.margin)


def refine_heading(scorer: FrameScorer, fit: PostureFit, searched_all: bool) -> PostureFit:
    """The winner at the headings around its own (free heading): after a whole-dictionary
    pass first turned by +-1/2 and +-1 `heading.sweep_deg` (kept by the margin), so that a
    heading that drifted while the posture compensated is put right; then by
    +-1 .. +-`heading.steps` steps of `heading.step_deg`."""
    hc = scorer.config.heading
    if hc.mode != "free" or hc.step_deg <= 0:
        return fit
    if searched_all and hc.sweep_deg > 0:
        wide = math.radians(hc.sweep_deg) * np.array([-1.0, -0.5, 0.5, 1.0])
        turned = scorer.fit_among(np.full(5, fit.prototype), np.append(fit.yaw, fit.yaw + wide))
        fit = scorer.with_margin(turned, fit, scorer.config.global_pass.margin)
    steps = np.arange(1, hc.steps + 1, dtype=np.float64)
    offsets = np.concatenate([[0.0], -steps[::-1], steps])  # 0, -k .. -1, 1 .. k
    yaws = fit.yaw + math.radians(hc.step_deg) * offsets
    return scorer.fit_among(np.full(yaws.size, fit.prototype), yaws)


class PostureFitter:
    """The posture fit of a show, frame after frame: `estimate(scorer, previous, now)`,
    `reset()`. Holds the whole-dictionary pass's schedule (when it last ran, and the
    representatives a split pass scored on the last posture frame)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.last_pass_t: float | None = None
        #: The representatives a split whole-dictionary pass scored on the last posture
        #: frame; their clusters' members are searched on this one.
        self.pending_representatives: np.ndarray | None = None
        #: When the steps beyond the dictionary last ran their full search (`beyond.full_every_s`).
        self.last_full_t: float | None = None
        #: The last posture frame's time (the arms are carried only from a recent one).
        self.last_posture_t: float | None = None

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit:
        """Best posture at the scorer's G: (prototype, yaw, perhaps rotations beyond the
        dictionary) with its total and per-camera scores and best shifts.

        Args:
            scorer: the frame's scorer.
            previous: the last posture frame's fit (None: this is the first).
            now: seconds, the frame's time (the whole-dictionary pass's schedule).
        """
        config = self.config
        gp = config.global_pass
        first = previous is None
        local: LocalSearch | None = None
        if first and config.heading.mode == "free" and config.initial_posture == "first":
            fit = initial_fit(scorer)
        else:
            local = local_search(scorer, previous, first and config.initial_posture == "search")
            fit = winner(*local)
        searched_all = False
        if self.pending_representatives is not None:
            fit = search_clusters(scorer, fit, self.pending_representatives)
            self.pending_representatives = None
            searched_all = True
        elif gp.every_s > 0 and (self.last_pass_t is None or now - self.last_pass_t >= gp.every_s - 1e-9):
            self.last_pass_t = now
            reps = best_representatives(scorer, fit)
            if gp.split and not (first and gp.initial):
                self.pending_representatives = reps
            else:
                fit = search_clusters(scorer, fit, reps)
                searched_all = True
        fit = refine_heading(scorer, fit, searched_all)
        if local is not None:
            gated = self.gated(previous, now)  # before carried_from notes this frame's time
            fit = beyond.beyond_dictionary(scorer, fit, local, self.carried_from(previous, now), gated)
        return fit

    def gated(self, previous: PostureFit | None, now: float) -> bool:
        """Whether this posture frame's steps beyond the dictionary may be skipped for a
        clear winner (`beyond.clear_score`). Not on the show's first posture frame (its
        start, searched once), and, with `beyond.full_every_s`, not on posture frames at
        most `beyond.carry_within_s` after the last: there the full search once every
        `full_every_s` is what puts the carried arms right, and the frames between carry
        them. Frames further apart (posture every 2nd or 4th frame) are each searched
        afresh, and those the gate may spare."""
        if previous is None or self.last_posture_t is None:
            return False
        return self.config.beyond.full_every_s <= 0 or not self.follows_closely(now)

    def follows_closely(self, now: float) -> bool:
        """Whether this posture frame lies at most `beyond.carry_within_s` after the last
        one (posture on every frame), so that the arms may be carried from it."""
        last = self.last_posture_t
        return last is not None and now - last <= self.config.beyond.carry_within_s + 1e-9

    def carried_from(self, previous: PostureFit | None, now: float) -> PostureFit | None:
        """The fit whose arms this posture frame's steps beyond the dictionary start from
        (`beyond.full_every_s`, `beyond.carry_within_s`), or None where their full search is
        due (and then its time is noted)."""
        cfg = self.config.beyond
        recent = self.follows_closely(now)
        self.last_posture_t = now
        if cfg.full_every_s <= 0 or previous is None or not recent:
            self.last_full_t = now
            return None
        if self.last_full_t is None or now - self.last_full_t >= cfg.full_every_s - 1e-9:
            self.last_full_t = now
            return None
        return previous
