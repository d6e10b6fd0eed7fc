"""`vfs synth`: render a scenario to a folder of footage with ground truth.

Output folder:
  cameras.json            camera set (docs/formats.md)
  <cam>.mkv               grey FFV1 video per camera (lossless; OpenCV reads it back exactly)
  background_<cam>.mkv    the empty stage, same camera
  ground_truth.jsonl      one record per frame (docs/formats.md)
  scenario.yaml           the scenario as run
  synth.json              what was rendered, and how long it took
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from app.records import pose_records, write_jsonl
from app.video import VIDEO_EXT, open_writer, read_frames
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.synth.render import RENDER_VERSION, SyntheticStage
from estimator.synth.scenario import Scenario, motion_for
from estimator.synth.stage import build_rig

log = logging.getLogger(__name__)


def load_footage(folder: Path) -> tuple[CameraSet, dict[str, list[np.ndarray]]]:
    """The camera set and every camera's frames of a folder written by `vfs synth`."""
    cameras = CameraSet.load(folder / "cameras.json")
    return cameras, {c.name: read_frames(folder / f"{c.name}{VIDEO_EXT}") for c in cameras.cameras}


def render_scenario(
    scenario: Scenario,
    base_dir: Path,
    body: Body,
    out_dir: Path,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Render `scenario` into `out_dir`; returns the summary also written to synth.json."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = scenario.stage.spec()
    cameras = build_rig(stage)
    motion = motion_for(scenario, body.skeleton, body.hb, base_dir)
    realism = scenario.realism.realism()
    renderer = SyntheticStage(body, cameras, stage, realism, seed=scenario.seed)
    fps = stage.fps
    cameras.save(out_dir / "cameras.json")
    (out_dir / "scenario.yaml").write_text(yaml.safe_dump(scenario.model_dump(), sort_keys=False))
    try:
        n_bg = round(scenario.background_s * fps)
        writers = [open_writer(out_dir / f"background_{c.name}{VIDEO_EXT}", fps, c.size_wh) for c in cameras.cameras]
        for i in range(n_bg):
            for w, img in zip(writers, renderer.render_empty(i), strict=True):
                w.write(img)
        for w in writers:
            w.release()

        writers = [open_writer(out_dir / f"{c.name}{VIDEO_EXT}", fps, c.size_wh) for c in cameras.cameras]
        F = motion.num_frames
        S = max(1, realism.motion_blur_subframes)
        R, root = motion.local_rotations, motion.root_positions
        fg_fraction = np.zeros(len(cameras.cameras))
        for f in range(F):
            if S > 1:
                # Sub-frames over the exposure before the frame time (nearest recorded postures).
                offs = np.linspace(-realism.exposure_s, 0.0, S) * fps
                idx = np.clip(np.rint(f + offs).astype(int), 0, F - 1)
                frame = renderer.render(R[idx], root[idx], f)
            else:
                frame = renderer.render(R[f : f + 1], root[f : f + 1], f)
            for c, (w, img) in enumerate(zip(writers, frame.images, strict=True)):
                w.write(img)
                fg_fraction[c] += frame.masks[c].mean() / F
            if progress is not None:
                progress(f + 1, F)
        for w in writers:
            w.release()
    finally:
        renderer.close()
    with open(out_dir / "ground_truth.jsonl", "w") as gt:
        write_jsonl(pose_records(body.skeleton, motion.local_rotations, motion.root_positions, motion.frame_time), gt)
    elapsed = time.perf_counter() - t0
    summary = {
        "scenario": scenario.name,
        "frames": motion.num_frames,
        "fps": fps,
        "duration_s": motion.num_frames / fps,
        "cameras": list(cameras.names),
        "motion_source": motion.source,
        "body": {"phenotype": body.phenotype.__dict__, "hb": body.hb},
        "foreground_fraction": dict(zip(cameras.names, fg_fraction.round(5).tolist(), strict=True)),
        "render_seconds": round(elapsed, 2),
        "render_version": RENDER_VERSION,
    }
    (out_dir / "synth.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
