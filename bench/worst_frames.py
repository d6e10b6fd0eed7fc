"""The worst failure frames of a suite run, with their overlays.

    .venv/bin/python bench/worst_frames.py --work W [--every 1] [--suffix _fitted-body] [--count 3] [--out DIR]

Reads each sequence's `ground_truth.jsonl` and `estimates_every<N><suffix>.jsonl` (written by
`vfs evaluate-suite --work W --every N`), ranks the posture frames of the whole suite by
their largest joint error, keeps the `count` worst (at most one per failure run, so that
three frames of one failure do not hide two others) and draws each with `vfs overlay`'s
drawing (app/overlay.py: the estimate's contour white, the smoothed posture yellow, the
truth green) into `--out`. Prints, per frame: sequence, frame, time, the error and the
joint it is largest at, the area's scores, and the PNG.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.evaluate import evaluate_files
from app.overlay import draw_overlays
from app.records import read_jsonl
from estimator.body import Body
from estimator.evaluation import FAILURE_THRESHOLD_M
from estimator.skeleton import DEFAULT_POSTURE_JOINTS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="a suite's work folder")
    ap.add_argument("--every", type=int, default=1, help="the posture interval whose estimates to read")
    ap.add_argument("--suffix", default="", help="the estimates' suffix: _default-body or _fitted-body")
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument(
        "--threshold", type=float, default=FAILURE_THRESHOLD_M, help="metres: a failure frame's largest joint error"
    )
    ap.add_argument("--out", type=Path, default=Path("/tmp/worst_frames"))
    args = ap.parse_args()
    name = f"estimates_every{args.every}{args.suffix}.jsonl"
    folders = sorted(p for p in args.work.iterdir() if (p / name).is_file())
    if not folders:
        raise SystemExit(f"no sequence folder under {args.work} holds {name}: run `vfs evaluate-suite` first")
    runs: list[tuple[float, Path, int]] = []  # the worst frame of each failure run
    for folder in folders:
        res = evaluate_files(
            folder.name, folder / name, folder / "ground_truth.jsonl", DEFAULT_POSTURE_JOINTS, args.threshold
        )
        err, frames = res.max_error_m, res.evaluated_frames
        fail = np.isfinite(err) & (err > args.threshold)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], fail.astype(np.int8), [0]])))
        for lo, hi in zip(edges[::2], edges[1::2], strict=True):
            k = lo + int(np.argmax(err[lo:hi]))
            runs.append((float(err[k]), folder, int(frames[k])))
    runs.sort(key=lambda r: -r[0])
    print(f"{len(runs)} failure runs in {len(folders)} sequences; the {min(args.count, len(runs))} worst:")
    for error, folder, frame in runs[: args.count]:
        est = {r["frame"]: r for r in read_jsonl(folder / name)}[frame]
        gt = {r["frame"]: r for r in read_jsonl(folder / "ground_truth.jsonl")}[frame]
        worst = max(
            DEFAULT_POSTURE_JOINTS, key=lambda j: np.linalg.norm(np.subtract(est["joints"][j], gt["joints"][j]))
        )
        body_file = folder.parent / f"body_fitted_{folder.name.split('-')[0]}.npz"
        body = Body.load(body_file) if args.suffix == "_fitted-body" else _body_of(folder)
        png = draw_overlays(body, folder, folder / name, [frame], args.out / folder.name)
        scores = {k: round(v, 3) for k, v in est["camera_scores"].items()}
        print(
            f"  {folder.name} frame {frame} ({frame / 100:.2f} s): {100 * error:.1f} cm at {worst}, "
            f"posture {est['posture_index']}, scores {scores} -> {png[0]}"
        )


def _body_of(folder: Path) -> Body:
    """The body the sequence was rendered with (its subject's, from the body cache)."""
    from app.cache import cached_body
    from app.console.settings import get_settings
    from estimator.synth.scenario import load_scenario

    scenario, _ = load_scenario(folder / "scenario.yaml")
    b, _ = cached_body(get_settings().cache_dir, scenario.body.phenotype(), scenario.body.match_faces)
    return b


if __name__ == "__main__":
    main()
