"""Why posture estimates fail: on every posture frame of rendered sequences (the suite's
work folder), the winner and the oracle -- the dictionary prototype nearest to the ground
truth by the largest root-relative joint error, turned to her heading -- are scored
together at the estimated G, and every failure frame gets one cause.

    .venv/bin/python bench/diagnose.py --work /tmp/suite_rec [--every 4] [--sequences S-M1-seq0 ...]
        [--config F.yaml]

Causes of a failure frame (largest world joint error over the posture joints > 0.15 m):
  position    the root-relative error is within 0.15 m: G is what is off;
  dictionary  even the oracle is over 0.15 m off (root-relative): no search can do it;
  similarity  the winner scores at least as high as the oracle: the similarity prefers
              the wrong posture to the nearest prototype (not necessarily to her true
              posture: see the line "her true posture scores higher");
  selection   the oracle scores higher but was not scored on this frame (not among the
              candidates: d1/d2 selection, successors, whole-dictionary pass);
  search      the oracle scores higher and was scored, at some heading: the tree or the
              heading variants let it go.
The line "her true posture scores higher" says how often her true posture (the ground
truth's rotations, skinned, at her true root) scores higher than the estimate's: where it
does, the similarity would prefer the truth and what failed is the search space (the
dictionary's postures, blending, arm recombination and refinement); where it does not, no
search could help. The line "the estimate with her arms"
swaps the halves: the estimate with her arms (her local rotations from each shoulder
down), and her torso and legs (at her true root) with the estimate's arms; where only the
second scores higher, the arms fit the wrong torso and cannot be put right alone. The
estimate, the oracle, the truth and the swaps are scored as one set, so their scores
compare.
The line "the estimate with her legs" scores three more variants of the estimate: with her
legs (her local rotations from each hip down), with her root's rotation (heading and tilt)
in place of its own, and as it is but where her root truly is (G and the hip height).
The sequences run one after the other with the default estimator, or the one of
--config (as `vfs evaluate-suite --config`; their start headings
from the ground truth's first frame, as the suite gives them), so a run takes a few
minutes for the whole recorded suite.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from app.cache import cached_body
from app.console.settings import get_settings
from app.records import read_jsonl
from app.schedule import passive_openmp_threads
from app.video import read_frames
from estimator.body import skin
from estimator.camera import CameraSet
from estimator.config import ConfigError, EstimatorConfig, load_config
from estimator.dictionary import PostureDictionary
from estimator.evaluation import FAILURE_THRESHOLD_M, errors_at_heading
from estimator.frames import FrameSet
from estimator.heading import root_heading, turn_root
from estimator.pipeline import Pipeline
from estimator.posture.fit import PostureFitter
from estimator.posture.limbs import limb_chains
from estimator.posture.scoring import FrameScorer, PostureFit
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, Skeleton, matrix_from_quat_wxyz, wrap_angle
from estimator.synth.scenario import load_scenario

CAUSES = ("position", "dictionary", "similarity", "selection", "search")
#: Her part put into the estimate (or the estimate's arms into her), scored against it.
SWAPS = ("arms", "torso", "legs", "root", "position")
#: The joints whose subtrees are the legs.
LEG_ROOTS = ("LeftUpLeg", "RightUpLeg")


class DiagnosingFitter:
    """The default posture fit, which also scores the oracle prototype (and her true
    posture, and the swaps) with each winner. Set `truth` (the frame's ground-truth record)
    before each `Pipeline.update`; each posture frame appends a record to `records`."""

    truth: dict[str, Any]

    def __init__(self, config: EstimatorConfig, skeleton: Skeleton, dictionary: PostureDictionary) -> None:
        self.inner = PostureFitter(config)
        self.skeleton = skeleton
        self.dictionary = dictionary
        names = list(dictionary.joint_names)
        self._pj = [names.index(n) for n in DEFAULT_POSTURE_JOINTS]
        self._names = names
        self._rel = dictionary.joints_body[:, self._pj] - dictionary.joints_body[:, :1]
        self._heading = root_heading(matrix_from_quat_wxyz(dictionary.rotations[:, 0]))
        self._leg_chains = limb_chains(skeleton, LEG_ROOTS)
        self.records: list[dict[str, Any]] = []

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit:
        scored: set[int] = set()
        scorer.scored = scored  # every prototype the fit scores as itself
        fit = self.inner.estimate(scorer, previous, now)
        scorer.scored = None
        g = scorer.g
        joints = np.array([self.truth["joints"][self._names[j]] for j in self._pj])
        joints -= np.array(self.truth["joints"][self._names[0]])
        h = float(root_heading(matrix_from_quat_wxyz(np.array(self.truth["rotations"][self._names[0]]))))
        err = errors_at_heading(self._rel, self._heading, joints, h)
        oracle = int(np.argmin(err))
        yaw = float(wrap_angle(h - self._heading[oracle]))
        # One set (so the scores compare): the estimate's posture (arm recombination and
        # refinement included), the oracle, and her true posture where she truly is.
        names = self._names
        truth_q = np.array([self.truth["rotations"][n] for n in names])
        rh = self.dictionary.root_height[fit.prototype]
        truth_root = np.array(self.truth["joints"][names[0]]) - np.array([g[0], rh, g[2]])
        # And the two halves swapped: the estimate with her arms (her local rotations from
        # each shoulder down), and her torso and legs, where she truly is, with the
        # estimate's arms.
        estimate = scorer.rotations_of(fit)
        her_arms, her_torso = estimate.copy(), truth_q.copy()
        for chain in scorer.index.arm_chains:
            her_arms[chain] = truth_q[chain]
            her_torso[chain] = estimate[chain]
        # And the estimate with her legs (her local rotations from each hip down).
        her_legs = estimate.copy()
        for chain in self._leg_chains:
            her_legs[chain] = truth_q[chain]
        # The estimate in the world frame (scored at yaw 0): with her root's rotation
        # (heading and tilt) in place of its own, and as it is but where her root truly is.
        at_her_root = turn_root(estimate, fit.yaw)
        her_root = at_her_root.copy()
        her_root[0] = truth_q[0]
        # Each skinned variant: (local rotations, root offset from G at the estimate's hip
        # height, yaw it is scored at).
        zero = np.zeros(3)
        variants = {
            "winner": (estimate, zero, fit.yaw),
            "truth": (truth_q, truth_root, 0.0),
            "her_arms": (her_arms, zero, fit.yaw),
            "her_torso": (her_torso, truth_root, 0.0),
            "her_legs": (her_legs, zero, fit.yaw),
            "her_root": (her_root, zero, 0.0),
            "her_position": (at_her_root, truth_root, 0.0),
        }
        rotations, roots, yaws = (np.stack(column) for column in zip(*variants.values(), strict=True))
        posed = skin(scorer.index.match_mesh, self.skeleton, matrix_from_quat_wxyz(rotations), roots)
        # The oracle is a prototype: its own vertices, at its heading, second in the set.
        proto_vertices = scorer.index.mesh.proto_vertices
        verts = np.concatenate([posed[:1], proto_vertices[oracle][None], posed[1:]]).astype(np.float32)
        names_in_set = ["winner", "oracle", *list(variants)[1:]]
        protos = np.full(len(names_in_set), fit.prototype)
        protos[1] = oracle
        score, _ = scorer.score_set(protos, np.insert(yaws, 1, yaw), vertices=verts)
        scores = dict(zip(names_in_set, score(np.arange(len(names_in_set))).tolist(), strict=True))
        self.records.append(
            {
                "frame": int(self.truth["frame"]),
                "winner": fit.prototype,
                "oracle": oracle,
                "oracle_error_m": float(err[oracle]),
                **{f"{name}_score": value for name, value in scores.items()},
                "oracle_scored": oracle in scored,
            }
        )
        return fit


def diagnose(
    folder: Path, every: int, cache_dir: Path, base: EstimatorConfig
) -> tuple[Counter[str], Counter[str], int, Counter[str]]:
    """Cause counts of one sequence's failure frames, how often each joint was the one
    furthest off on them, its number of posture frames, and how often her true posture
    scores higher than the estimate ("failure"/"other" frames, "..._truth_higher"; "..._her_{part}_higher"
    for each part of SWAPS)."""
    sc, _ = load_scenario(folder / "scenario.yaml")
    body, _ = cached_body(cache_dir, sc.body.phenotype(), sc.body.match_faces)
    d = PostureDictionary.load(folder.parent / f"dictionary_{folder.name}.npz")
    cams = CameraSet.load(folder / "cameras.json")
    truth = read_jsonl(folder / "ground_truth.jsonl")
    root = matrix_from_quat_wxyz(np.array(truth[0]["rotations"][body.skeleton.names[0]]))
    start = float(np.degrees(root_heading(root)))
    bgs = {c.name: read_frames(folder / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    videos = {c.name: read_frames(folder / f"{c.name}.mkv") for c in cams.cameras}
    config = base.model_copy(update={"posture_every": every, "initial_heading_deg": start})
    fitter = DiagnosingFitter(config, body.skeleton, d)
    pipe = Pipeline(body, d, cams, config, bgs, fitter=fitter)
    names = list(body.skeleton.names)
    pj = [names.index(n) for n in DEFAULT_POSTURE_JOINTS]
    causes: Counter[str] = Counter()
    worst: Counter[str] = Counter()
    frames = 0
    truth_higher: Counter[str] = Counter()
    fps = cams.cameras[0].fps
    for f in range(min(len(v) for v in videos.values())):
        fitter.truth = truth[f]
        before = len(fitter.records)
        e = pipe.update(FrameSet(f, f / fps, {n: v[f] for n, v in videos.items()}))
        if not e.posture_estimated or e.joints is None or len(fitter.records) == before:
            continue
        frames += 1
        rec = fitter.records[-1]
        gt = np.array([truth[f]["joints"][n] for n in DEFAULT_POSTURE_JOINTS])
        est = e.joints[pj]
        error = np.linalg.norm(est - gt, axis=1)
        kind = "failure" if error.max() > FAILURE_THRESHOLD_M else "other"
        truth_higher[kind] += 1
        truth_higher[f"{kind}_truth_higher"] += rec["truth_score"] > rec["winner_score"]
        for part in SWAPS:
            truth_higher[f"{kind}_her_{part}_higher"] += rec[f"her_{part}_score"] > rec["winner_score"]
        if kind == "other":
            continue
        worst[DEFAULT_POSTURE_JOINTS[int(np.argmax(error))]] += 1
        relative = np.linalg.norm((est - est[:1]) - (gt - gt[:1]), axis=1).max()
        if relative <= FAILURE_THRESHOLD_M:
            causes["position"] += 1
        elif rec["oracle_error_m"] > FAILURE_THRESHOLD_M:
            causes["dictionary"] += 1
        elif rec["winner_score"] >= rec["oracle_score"]:
            causes["similarity"] += 1
        elif not rec["oracle_scored"]:
            causes["selection"] += 1
        else:
            causes["search"] += 1
    return causes, worst, frames, truth_higher


def main() -> None:
    passive_openmp_threads()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="the suite's work folder (vfs evaluate-suite --work)")
    ap.add_argument("--every", type=int, default=4, help="posture interval (frames)")
    ap.add_argument("--sequences", nargs="*", help="sequence folder names (default: all in --work)")
    ap.add_argument("--json", type=Path, help="also write the counts as JSON")
    ap.add_argument("--config", type=Path, help="estimator config YAML (default: the defaults)")
    args = ap.parse_args()
    try:
        base = load_config(args.config)
    except (ValueError, FileNotFoundError, ConfigError) as exc:
        raise SystemExit(str(exc)) from None
    names = args.sequences or sorted(p.name for p in args.work.iterdir() if (p / "ground_truth.jsonl").is_file())
    if not names:
        raise SystemExit(f"no rendered sequences in {args.work}: run vfs evaluate-suite --work {args.work} first")
    cache_dir = get_settings().cache_dir
    total: Counter[str] = Counter()
    worst_total: Counter[str] = Counter()
    truth_total: Counter[str] = Counter()
    frames = 0
    rows = {}
    for name in names:
        folder = args.work / name
        if not (folder.parent / f"dictionary_{name}.npz").is_file():
            raise SystemExit(f"{folder}: no dictionary_{name}.npz beside it (a recorded-suite work folder is needed)")
        causes, worst, n, truth_higher = diagnose(folder, args.every, cache_dir, base)
        rows[name] = {"posture_frames": n, **causes, "worst_joints": dict(worst), **truth_higher}
        total += causes
        truth_total += truth_higher
        worst_total += worst
        frames += n
        print(f"{name:12s} {n:5d} posture frames, failures: " + ", ".join(f"{c} {causes[c]}" for c in CAUSES))
    fails = sum(total.values())
    print(f"all: {frames} posture frames, {fails} failure frames ({100 * fails / max(frames, 1):.1f}%)")
    for c in CAUSES:
        print(f"  {c:10s} {total[c]:5d}  {100 * total[c] / max(fails, 1):5.1f}% of failure frames")
    print(
        "  the joint furthest off: "
        + ", ".join(f"{j} {100 * k / max(fails, 1):.0f}%" for j, k in worst_total.most_common(6))
    )
    print(
        "  her true posture scores higher than the estimate on "
        + ", ".join(
            f"{100 * truth_total[f'{k}_truth_higher'] / max(truth_total[k], 1):.0f}% of the {truth_total[k]} {k} frames"
            for k in ("failure", "other")
        )
    )

    def on_failures(part: str) -> str:
        return f"{100 * truth_total[f'failure_her_{part}_higher'] / max(truth_total['failure'], 1):.0f}%"

    print(
        "  on the failure frames, the estimate with her arms scores higher than the estimate on "
        + f"{on_failures('arms')}, her torso and legs with the estimate's arms on {on_failures('torso')}"
    )
    print(
        "  on the failure frames, the estimate with her legs scores higher than the estimate on "
        + f"{on_failures('legs')}, the estimate with her root's rotation (heading and tilt) on "
        + f"{on_failures('root')}, the estimate where her root truly is on {on_failures('position')}"
    )
    if args.json:
        args.json.write_text(json.dumps({"every": args.every, "sequences": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
