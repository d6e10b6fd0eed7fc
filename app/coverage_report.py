"""`vfs dictionary coverage`: does our rehearsal cover this choreography? Every frame of the
given recordings against a dictionary (estimator/coverage.py): a table per recording, the
frames furthest from any prototype named by file and time, and a histogram PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from estimator.body import Body
from estimator.coverage import Coverage, coverage
from estimator.dictionary import PostureDictionary
from estimator.retarget import Motion
from estimator.skeleton import matrix_from_quat_wxyz

#: How many of the furthest frames the report names.
FURTHEST = 10
#: Histogram image size, pixels, and its bins.
HIST_WH, HIST_BINS = (720, 360), 30


def coverage_report(
    dictionary: PostureDictionary, body: Body, motions: list[Motion]
) -> tuple[dict[str, Any], Coverage]:
    """The report (per recording and overall: frames, median, 95th percentile and largest
    joint distance in cm, the share of frames that no prototype lies within the dictionary's
    d1 threshold of; the furthest frames by file and second)
    and the per-frame figures. The motions must be in the body's rig, at one rate."""
    if tuple(dictionary.joint_names) != tuple(body.skeleton.names):
        raise ValueError("the dictionary was built for another rig than this body; give its body (--body)")
    if not motions:
        raise ValueError("no recordings given")
    rotations = np.concatenate([m.local_rotations for m in motions])
    which = np.concatenate([np.full(m.num_frames, i) for i, m in enumerate(motions)])
    frame = np.concatenate([np.arange(m.num_frames) for m in motions])
    idx = body.skeleton.indices(dictionary.posture_joints)
    cov = coverage(body.skeleton, matrix_from_quat_wxyz(dictionary.rotations), rotations, idx)
    threshold_deg = float(np.degrees(dictionary.threshold_rad))

    def figures(mask: np.ndarray) -> dict[str, Any]:
        cm, deg = cov.joint_cm[mask], cov.angle_deg[mask]
        return {
            "frames": int(mask.sum()),
            "joint_cm_median": round(float(np.median(cm)), 3),
            "joint_cm_p95": round(float(np.percentile(cm, 95)), 3),
            "joint_cm_max": round(float(cm.max()), 3),
            "beyond_threshold_share": round(float(np.mean(deg > threshold_deg + 1e-9)), 4),
        }

    furthest = []
    for i in np.argsort(-cov.joint_cm, kind="stable")[:FURTHEST]:
        p = int(cov.nearest[i])
        furthest.append(
            {
                "file": motions[which[i]].source,
                "time_s": round(float(frame[i] * motions[which[i]].frame_time), 3),
                "joint_cm": round(float(cov.joint_cm[i]), 3),
                "angle_deg": round(float(cov.angle_deg[i]), 3),
                "nearest": {
                    "prototype": p,
                    "file": dictionary.sources[int(dictionary.source_file[p])],
                    "frame": int(dictionary.source_frame[p]),
                },
            }
        )
    report = {
        "dictionary_prototypes": dictionary.num_prototypes,
        "threshold_deg": round(threshold_deg, 4),
        "recordings": {m.source: figures(which == i) for i, m in enumerate(motions)},
        "all": figures(np.ones(len(which), dtype=bool)),
        "furthest": furthest,
    }
    return report, cov


def histogram_png(values_cm: np.ndarray, title: str) -> bytes:
    """A histogram of joint distances (cm) as PNG: bars of frame counts per bin, the axes
    labelled; drawn with OpenCV (the project has no plotting library on the server)."""
    W, H = HIST_WH
    left, right, top, bottom = 60, 20, 40, 50
    img = np.full((H, W, 3), 255, np.uint8)
    top_cm = max(float(values_cm.max()), 1e-3)
    counts, _ = np.histogram(values_cm, bins=HIST_BINS, range=(0.0, top_cm))
    peak = max(int(counts.max()), 1)
    bar_w = (W - left - right) / HIST_BINS
    for k, n in enumerate(counts):
        x0 = int(left + k * bar_w)
        y0 = int(H - bottom - (H - top - bottom) * n / peak)
        cv2.rectangle(img, (x0 + 1, y0), (int(x0 + bar_w) - 1, H - bottom), (180, 120, 40), -1)
    cv2.line(img, (left, H - bottom), (W - right, H - bottom), (0, 0, 0), 1)
    cv2.line(img, (left, top), (left, H - bottom), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title, (left, 25), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    for frac in (0.0, 0.5, 1.0):
        x = int(left + frac * (W - left - right))
        cv2.putText(img, f"{frac * top_cm:.1f}", (x - 12, H - bottom + 18), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "mean joint distance to the nearest prototype, cm", (left, H - 12), font, 0.45, (0, 0, 0), 1)
    cv2.putText(img, f"{peak}", (8, top + 10), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "frames", (8, top + 28), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("the histogram could not be encoded as PNG")
    return data.tobytes()


def write_coverage(report: dict[str, Any], cov: Coverage, out: Path) -> list[Path]:
    """coverage.json and coverage.png in `out`."""
    import json

    out.mkdir(parents=True, exist_ok=True)
    written = [out / "coverage.json", out / "coverage.png"]
    written[0].write_text(json.dumps(report, indent=2) + "\n")
    written[1].write_bytes(histogram_png(cov.joint_cm, f"coverage: {len(cov.joint_cm)} frames"))
    return written
