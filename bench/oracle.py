"""How close a dictionary can come to a performance at all: per frame, the prototype nearest
to the ground truth by the largest joint error (root-relative, posture joints), either at the
prototypes' recorded headings or turned to the performer's heading.

    .venv/bin/python bench/oracle.py --dictionary D.npz --ground-truth G.jsonl [--every 25]

A frame whose nearest prototype is over 0.15 m off cannot be estimated right by any search.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.records import read_jsonl
from estimator.dictionary import PostureDictionary
from estimator.evaluation import FAILURE_THRESHOLD_M, errors_at_heading
from estimator.heading import root_heading
from estimator.skeleton import DEFAULT_POSTURE_JOINTS, matrix_from_quat_wxyz


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dictionary", type=Path, required=True)
    ap.add_argument("--ground-truth", type=Path, required=True)
    ap.add_argument("--every", type=int, default=25, help="print every n-th frame")
    args = ap.parse_args()
    d = PostureDictionary.load(args.dictionary)
    gt = read_jsonl(args.ground_truth)
    names = list(d.joint_names)
    pj = [names.index(n) for n in DEFAULT_POSTURE_JOINTS]
    protos = d.joints_body[:, pj] - d.joints_body[:, :1]
    heading = root_heading(matrix_from_quat_wxyz(d.rotations[:, 0]))
    free_all, recorded_all = [], []
    for f, rec in enumerate(gt):
        joints = np.array([rec["joints"][names[j]] for j in pj])
        joints -= np.array(rec["joints"][names[0]])
        h = float(root_heading(matrix_from_quat_wxyz(np.array(rec["rotations"][names[0]]))))
        free = float(errors_at_heading(protos, heading, joints, h).min())
        recorded = float(np.linalg.norm(protos - joints, axis=-1).max(axis=1).min())
        free_all.append(free)
        recorded_all.append(recorded)
        if f % args.every == 0:
            print(f"frame {f}: nearest prototype {free:.2f} m at her heading, {recorded:.2f} m at recorded headings")
    for label, v in (("at her heading", free_all), ("at recorded headings", recorded_all)):
        a = np.array(v)
        print(
            f"{label}: mean {a.mean():.3f} m, over {FAILURE_THRESHOLD_M} m on "
            f"{100 * np.mean(a > FAILURE_THRESHOLD_M):.1f}% of frames"
        )


if __name__ == "__main__":
    main()
