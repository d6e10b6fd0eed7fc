from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.video import open_writer, read_frames
from estimator.skeleton import forward_kinematics
from estimator.synth.scenario import Scenario, ScenarioError, load_scenario, motion_for
from tests.conftest import REPO, needs_gl, needs_shared

SCENARIOS = REPO / "configs" / "scenarios"


def test_video_round_trip_is_lossless(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (480, 640), dtype=np.uint8) for _ in range(4)]
    p = tmp_path / "v.mkv"
    w = open_writer(p, 100.0, (640, 480))
    for f in frames:
        w.write(f)
    w.release()
    back = read_frames(p)
    assert len(back) == 4
    for a, b in zip(frames, back, strict=True):
        np.testing.assert_array_equal(a, b)


def test_scenario_errors_name_the_field(tmp_path: Path) -> None:
    p = tmp_path / "s.yaml"
    p.write_text("name: x\nstage: {hfov_deg: 500}\nrealism: {shadow_ratio: 2}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert "stage.hfov_deg" in str(info.value) and "realism.shadow_ratio" in str(info.value)
    p.write_text("name: x\nmotion: {procedural: {steps: [{pose: moonwalk}]}}\n")
    scenario, base = load_scenario(p)
    with pytest.raises(ValueError, match="unknown pose 'moonwalk'"):
        motion_for(scenario, _skeleton(), 0.9, base)


def _skeleton():
    from app.cache import cached_body
    from app.console.settings import get_settings
    from estimator.body import Phenotype

    return cached_body(get_settings().cache_dir, Phenotype())[0].skeleton


def _joint_coverage(body, scenario: Scenario, base: Path, n_frames: int) -> dict[str, float]:
    """Fraction of ground-truth joint projections (inside the image) that fall on the
    rendered body, per camera, over n_frames spread across the performance."""
    from estimator.synth.render import SyntheticStage
    from estimator.synth.stage import build_rig

    motion = motion_for(scenario, body.skeleton, body.hb, base)
    cams = build_rig(scenario.stage.spec())
    stage = SyntheticStage(body, cams, scenario.stage.spec(), scenario.realism.realism(), seed=scenario.seed)
    _, P = forward_kinematics(body.skeleton, motion.local_rotations, motion.root_positions)
    hits = np.zeros(len(cams.cameras))
    total = np.zeros(len(cams.cameras))
    try:
        for f in np.linspace(0, motion.num_frames - 1, n_frames).astype(int):
            frame = stage.render(motion.local_rotations[f : f + 1], motion.root_positions[f : f + 1], int(f))
            for c, cam in enumerate(cams.cameras):
                px = np.rint(cam.project(P[f])).astype(int)
                W, H = cam.size_wh
                inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
                assert inside.all(), f"frame {f}: joints outside camera {cam.name}"
                hits[c] += frame.masks[c][px[:, 1], px[:, 0]].sum()
                total[c] += len(px)
    finally:
        stage.close()
    return {cam.name: float(h / t) for cam, h, t in zip(cams.cameras, hits, total, strict=True)}


@needs_gl
def test_procedural_joints_fall_on_the_rendered_body(body) -> None:
    scenario, base = load_scenario(SCENARIOS / "pair0_short.yaml")
    coverage = _joint_coverage(body, scenario, base, 40)
    assert all(v >= 0.99 for v in coverage.values()), coverage


@needs_gl
@needs_shared
def test_bvh_driven_joints_fall_on_the_rendered_body(body) -> None:
    scenario, base = load_scenario(SCENARIOS / "bvh_walk_pair0.yaml")
    coverage = _joint_coverage(body, scenario, base, 40)
    assert all(v >= 0.99 for v in coverage.values()), coverage


@needs_gl
def test_render_scenario_writes_everything(body, tmp_path: Path) -> None:
    from app.synth import render_scenario

    scenario, base = load_scenario(SCENARIOS / "pair0_short.yaml")
    short = scenario.model_copy(update={"duration_s": 0.3, "background_s": 0.05})
    summary = render_scenario(short, base, body, tmp_path)
    assert summary["frames"] == 30
    for cam in ("cam0", "cam1"):
        frames = read_frames(tmp_path / f"{cam}.mkv")
        assert len(frames) == 30 and frames[0].shape == (480, 640)
        assert len(read_frames(tmp_path / f"background_{cam}.mkv")) == 5
        assert summary["foreground_fraction"][cam] > 0.005
    rows = [json.loads(line) for line in (tmp_path / "ground_truth.jsonl").read_text().splitlines()]
    assert len(rows) == 30
    assert rows[1]["frame"] == 1 and rows[1]["t"] == pytest.approx(0.01)
    assert set(rows[0]["joints"]) == set(body.skeleton.names)
    assert rows[0]["rotations"]["Hips"][0] > 0.9
    from estimator.camera import CameraSet

    assert CameraSet.load(tmp_path / "cameras.json").names == ("cam0", "cam1")


@needs_gl
def test_motion_blur_and_realism_switches(body) -> None:
    """Motion blur averages sub-frames (the moving body smears); switching realism off
    gives a noise-free, shadow-free image whose background is constant over time."""
    from estimator.synth.render import Realism, SyntheticStage
    from estimator.synth.stage import StageSpec, build_rig

    scenario, base = load_scenario(SCENARIOS / "pair0_short.yaml")
    motion = motion_for(scenario, body.skeleton, body.hb, base)
    spec = StageSpec(pairs=(0,))
    cams = build_rig(spec)
    f = 100  # walking at full speed
    plain = Realism(shadows=False, noise_sigma=0.0, flicker=0.0)
    stage = SyntheticStage(body, cams, spec, plain)
    try:
        sharp = stage.render(motion.local_rotations[f : f + 1], motion.root_positions[f : f + 1], f)
        idx = np.array([f - 4, f - 2, f])
        blurred = stage.render(motion.local_rotations[idx], motion.root_positions[idx], f)
        empty_a, empty_b = stage.render_empty(0), stage.render_empty(1)
    finally:
        stage.close()
    for c in range(2):
        assert blurred.masks[c].sum() > sharp.masks[c].sum()  # union of sub-frame silhouettes
        assert np.abs(blurred.images[c].astype(int) - sharp.images[c]).max() > 20
        np.testing.assert_array_equal(empty_a[c], empty_b[c])
        # Outside the body the frame is exactly the empty stage (no shadow, no noise).
        outside = ~blurred.masks[c]
        np.testing.assert_array_equal(sharp.images[c][outside], empty_a[c][outside])
