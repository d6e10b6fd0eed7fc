"""Beyond the dictionary: the steps after the search that change the winner's posture
(beyond the paper; each off by default, `beyond.*` settings).

* `blend`: the winner slerped towards the best other local candidates (estimator/posture/blend.py);
* `recombine_bases`: the winner's arms (and those of the best runners-up) swapped for
  other candidates' (`recombine_arms`, estimator/posture/limbs.py);
* `dictionary_arms`: each arm swapped for arms from all over the dictionary, coarse to
  fine (estimator/posture/limbs.py);
* `carried_arms`: between the full searches (`beyond.full_every_s`), each arm started from
  the last posture frame's arm instead, and fine only;
* `refine_turns`: single joints turned while the score rises (estimator/posture/limbs.py).

Each takes the frame's `FrameScorer` and the fit so far, and returns a fit that scores at
least as high as the one it was given, in the same set.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.heading import turn_root
from estimator.posture.blend import blended_postures
from estimator.posture.limbs import (
    best_turns,
    distinct_limbs,
    limb_shapes,
    nearest_limbs,
    turned_joints,
    with_limb,
)
from estimator.posture.scoring import FrameScorer, FrameSearch, LocalSearch, PostureFit, by_score
from estimator.posture.search import SearchResult


def _repeated(fit: PostureFit, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n,) copies of the fit's prototype and yaw."""
    return np.full(n, fit.prototype), np.full(n, fit.yaw)


def blend(
    scorer: FrameScorer, fit: PostureFit, local: LocalSearch, candidates: int, fractions: tuple[float, ...]
) -> PostureFit:
    """`fit` blended towards each of the `candidates` best-scoring other local candidates
    (each at its own yaw) by each of `fractions`, if a blend scores higher than `fit`
    itself."""
    fsr, result = local
    others = [pos for pos in by_score(result) if int(fsr.candidates[pos]) != fit.prototype][:candidates]
    if not others:
        return fit
    rotations = scorer.dictionary.rotations
    # The others turned into the winner's frame (its yaw applied on scoring): a
    # candidate's heading relative to the winner's is blended like any joint.
    towards = np.stack(
        [turn_root(rotations[int(fsr.candidates[pos])], float(fsr.yaws[pos]) - fit.yaw) for pos in others]
    )
    current = scorer.rotations_of(fit)
    rows = np.concatenate([current[None], blended_postures(current, towards, np.array(fractions))])
    scores, per_cam = scorer.score_postures(rows, *_repeated(fit, len(rows)))
    best = int(np.argmax(scores))  # the first of equals: the winner stays on a tie
    if best == 0:
        return fit
    return scorer.refit(fit, rows[best], float(scores[best]), per_cam[best])


def _best_limb(
    scorer: FrameScorer, fit: PostureFit, current: np.ndarray, donors: np.ndarray, arm: int
) -> tuple[np.ndarray, float, dict[str, tuple[float, np.ndarray]]]:
    """The best-scoring of `current` (J, 4) and `current` with the arm `arm`
    (`SearchIndex.arm_chains`) of each of `donors` (K, J, 4), scored as one set with
    `current` first (the first of equals: the current arm stays on a tie): its rotations,
    score and per-camera scores."""
    rows = np.concatenate([current[None], with_limb(current, donors, scorer.index.arm_chains[arm])])
    scores, per_cam = scorer.score_postures(rows, *_repeated(fit, len(rows)), arm)
    best = int(np.argmax(scores))
    return rows[best], float(scores[best]), per_cam[best]


def arm_donors(fsr: FrameSearch, result: SearchResult, winner: int, count: int) -> np.ndarray:
    """The `count` best-scoring prototypes of the local search other than `winner`."""
    protos = [int(fsr.candidates[pos]) for pos in by_score(result)]
    return np.array([p for p in dict.fromkeys(protos) if p != winner][:count], np.int64)


def recombine_arms(scorer: FrameScorer, fit: PostureFit, donors: np.ndarray, distinct_deg: float = 0.0) -> PostureFit:
    """`fit` with each arm in turn (`SearchIndex.arm_chains`) replaced by the donor's that
    scores best, if any scores higher than keeping it; with `distinct_deg`, only the donors
    whose arm differs by that much from the arms tried before (`distinct_limbs`)."""
    if donors.size == 0:
        return fit
    current = scorer.rotations_of(fit)
    donor_rotations = scorer.dictionary.rotations[donors]
    for arm, chain in enumerate(scorer.index.arm_chains):
        arms = donor_rotations
        if distinct_deg > 0:
            arms = donor_rotations[distinct_limbs(current, donor_rotations, chain, math.radians(distinct_deg))]
        current, score, per_cam = _best_limb(scorer, fit, current, arms, arm)
    return scorer.refit(fit, current, score, per_cam)


def recombine_bases(
    scorer: FrameScorer, fit: PostureFit, local: LocalSearch, donors: int, bases: int, distinct_deg: float = 0.0
) -> PostureFit:
    """Arm recombination of the winner and of the `bases` - 1 best other local candidates
    (each at its own yaw, each with its `donors` best other candidates' arms), and the best
    of them, scored as one set: a runner-up with the right torso and a wrong arm may beat
    the winner once its arm is put right."""
    fsr, result = local
    winner_donors = arm_donors(fsr, result, fit.prototype, donors)
    fits = [recombine_arms(scorer, fit, winner_donors, distinct_deg)]
    others = winner_donors[: bases - 1].tolist()
    if not others:
        return fits[0]
    yaw_of = {int(fsr.candidates[pos]): float(fsr.yaws[pos]) for pos in result.scores}
    for p in others:
        base = PostureFit(prototype=p, yaw=yaw_of[p], score=0.0, camera_scores={}, shifts_px={})
        fits.append(recombine_arms(scorer, base, arm_donors(fsr, result, p, donors), distinct_deg))
    rows = np.stack([scorer.rotations_of(f) for f in fits])
    protos = np.array([f.prototype for f in fits])
    scores, per_cam = scorer.score_postures(rows, protos, np.array([f.yaw for f in fits]))
    best = int(np.argmax(scores))  # the winner's on a tie
    return scorer.refit(fits[best], rows[best], float(scores[best]), per_cam[best])


def arm_search(
    scorer: FrameScorer, fit: PostureFit, coarse: list[np.ndarray], near: int, spacing_m: float
) -> PostureFit:
    """`fit` with each arm in turn (`SearchIndex.arm_chains`) replaced by the best of that
    arm's `coarse` postures (K, J, 4) wxyz (only their arm is read), then by the best of the
    `near` dictionary arms nearest the best so far (`nearest_limbs`), where one scores
    higher than keeping it: a coarse-to-fine search in the space of the arm alone."""
    index = scorer.index
    rotations = scorer.dictionary.rotations
    current = scorer.rotations_of(fit)
    result = fit
    for arm, (chain, shapes, start) in enumerate(zip(index.arm_chains, index.arm_shapes, coarse, strict=True)):
        current, score, per_cam = _best_limb(scorer, fit, current, start, arm)
        if near > 0:
            target = limb_shapes(scorer.skeleton, current[None], chain)[0]
            closest = nearest_limbs(shapes, target, near, spacing_m)
            if closest.size:
                current, score, per_cam = _best_limb(scorer, fit, current, rotations[closest], arm)
        result = scorer.refit(fit, current, score, per_cam)
    return result


def dictionary_arms(scorer: FrameScorer, fit: PostureFit, near: int, spacing_m: float) -> PostureFit:
    """`arm_search` starting from the arms spread over the dictionary
    (`SearchIndex.arm_spread`): an arm that moves on its own is found wherever it is."""
    rotations = scorer.dictionary.rotations
    return arm_search(scorer, fit, [rotations[spread] for spread in scorer.index.arm_spread], near, spacing_m)


def carried_arms(scorer: FrameScorer, fit: PostureFit, last: PostureFit, near: int, spacing_m: float) -> PostureFit:
    """`arm_search` starting from the arms of the last posture frame's fit `last`: at the
    cameras' rate an arm moves little between posture frames, so the arm found there and
    the dictionary's arms nearest it stand in for the search over every arm and the local
    candidates' arms."""
    previous = scorer.rotations_of(last)[None]
    return arm_search(scorer, fit, [previous for _ in scorer.index.arm_chains], near, spacing_m)


def refine_turns(scorer: FrameScorer, fit: PostureFit, steps_deg: tuple[float, ...]) -> PostureFit:
    """`fit` with the joints of `SearchIndex.refine_joints` turned, step by step of
    `steps_deg`, wherever that raises the summed score."""
    joints = scorer.index.refine_joints
    current = scorer.rotations_of(fit)
    result = fit
    for step in steps_deg:
        turned = turned_joints(current, joints, math.radians(step))
        scores, per_cam = scorer.score_postures(
            np.concatenate([current[None], turned]), *_repeated(fit, 1 + len(turned))
        )
        gains = scores[1:] - scores[0]
        if not (gains > 0).any():
            result = scorer.refit(fit, current, float(scores[0]), per_cam[0])
            continue
        # Every joint's best turn at once, against the single best turn and no turn.
        rows = np.stack([current, turned[int(np.argmax(gains))], best_turns(current, turned, gains, joints)])
        scores, per_cam = scorer.score_postures(rows, *_repeated(fit, len(rows)))
        best = int(np.argmax(scores))
        current = rows[best]
        result = scorer.refit(fit, current, float(scores[best]), per_cam[best])
    return result


def in_doubt(fit: PostureFit, clear_score: float) -> bool:
    """Whether a fit's silhouettes disagree enough with hers (mean per-camera score below
    `clear_score`) for the steps beyond the dictionary to be worth their cost."""
    if clear_score >= 1.0 or not fit.camera_scores:
        return True
    return fit.score / len(fit.camera_scores) < clear_score


def beyond_dictionary(
    scorer: FrameScorer,
    fit: PostureFit,
    local: LocalSearch,
    carried_from: PostureFit | None = None,
    gated: bool = True,
) -> PostureFit:
    """The steps `beyond.*` turns on, in order: blending, arm recombination, refinement;
    with `gated`, none where the winner is clear (`beyond.clear_score`), and with
    `beyond.stop_when_clear` none after a step that leaves it clear. With `carried_from`
    (the last posture frame's fit, between the full searches of `beyond.full_every_s`), the
    arms start from its arms (`carried_arms`) instead of the candidates' and the
    dictionary's, and the gate does not apply: a carried frame costs a few views and follows
    an arm already found. `PostureFitter.gated` says which other frames the gate spares."""
    cfg = scorer.config.beyond
    gate = gated and carried_from is None
    if gate and not in_doubt(fit, cfg.clear_score):
        return fit
    stop = gate and cfg.stop_when_clear  # `beyond.stop_when_clear`: end once a step leaves it clear
    if cfg.blend_candidates > 0:
        fit = blend(scorer, fit, local, cfg.blend_candidates, cfg.blend_fractions)
        if stop and not in_doubt(fit, cfg.clear_score):
            return fit
    if carried_from is not None and (cfg.arm_donors > 0 or cfg.arm_spread > 0):
        fit = carried_arms(scorer, fit, carried_from, cfg.arm_near, cfg.arm_near_spacing_m)
    else:
        if cfg.arm_donors > 0:
            fit = recombine_bases(scorer, fit, local, cfg.arm_donors, cfg.arm_bases, cfg.arm_distinct_deg)
            if stop and not in_doubt(fit, cfg.clear_score):
                return fit
        if cfg.arm_spread > 0:
            fit = dictionary_arms(scorer, fit, cfg.arm_near, cfg.arm_near_spacing_m)
    if cfg.refine_steps_deg:
        fit = refine_turns(scorer, fit, cfg.refine_steps_deg)
    return fit
