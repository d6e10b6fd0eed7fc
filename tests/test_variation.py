from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from app.suite import untested_parts
from estimator.retarget import Motion
from estimator.synth.scenario import append_blended, cross_fade_frames, heading_deg, motion_for
from estimator.synth.variation import vary_motion
from tests.conftest import REPO, needs_shared


def _walk(n: int = 120, heading_deg_: float = 0.0, fps: float = 60.0) -> Motion:
    """A synthetic 3-joint motion walking along its heading at 1 m/s, knee swinging."""
    t = np.arange(n) / fps
    rots = np.tile(np.eye(3), (n, 3, 1, 1))
    rots[:, 0] = Rotation.from_euler("y", heading_deg_, degrees=True).as_matrix()
    rots[:, 2] = Rotation.from_euler("x", 40 * np.sin(2 * np.pi * t)[:, None], degrees=True).as_matrix()
    h = np.radians(heading_deg_)
    root = np.stack([np.sin(h) * t, np.full(n, 0.9), np.cos(h) * t], axis=1)
    return Motion(rots, root, 1 / fps, "walk")


def test_blended_segments_continue_without_a_jump() -> None:
    a, b = _walk(120, 0.0), _walk(120, -50.0)
    out = append_blended(a, b, 30)
    assert out.num_frames == 120 + 120 - 30
    # The second part was turned to continue the first's heading (plus no extra turn).
    assert abs(heading_deg(out.local_rotations[-1, 0]) - 0.0) < 1e-6
    steps = np.linalg.norm(np.diff(out.root_positions, axis=0), axis=1)
    assert steps.max() < 2.5 / 60  # never faster than 2.5 m/s
    angle_steps = [
        (
            Rotation.from_matrix(out.local_rotations[i + 1, 2]) * Rotation.from_matrix(out.local_rotations[i, 2]).inv()
        ).magnitude()
        for i in range(out.num_frames - 1)
    ]
    assert max(angle_steps) < np.radians(8)
    turned = append_blended(a, b, 30, turn_deg=90.0)
    assert abs(heading_deg(turned.local_rotations[-1, 0]) - 90.0) < 1e-6


def test_variations_differ_from_every_source_frame_but_stay_close() -> None:
    m = _walk(120)
    v = vary_motion(m, np.random.default_rng(3), fps=60.0)
    assert abs(v.num_frames - 120) < 20
    knee_src = Rotation.from_matrix(m.local_rotations[:, 2]).as_rotvec()
    knee_var = Rotation.from_matrix(v.local_rotations[:, 2]).as_rotvec()
    nearest = np.linalg.norm(knee_var[:, None] - knee_src[None], axis=-1).min(axis=1)
    assert nearest.min() > 1e-6  # no frame is a copy
    assert np.degrees(nearest).max() < 12  # and every one is near the recorded movement
    np.testing.assert_allclose(
        [heading_deg(R) for R in v.local_rotations[:, 0]], 0.0, atol=3.01
    )  # the root only gets the jitter


def test_untested_parts_cut_out_the_spans() -> None:
    m = _walk(600, fps=100.0)  # 6 s
    parts = untested_parts(m, [(1.0, 2.0), (4.5, None)], margin_s=0.005)
    spans = [tuple(float(x) for x in p.source.split("@")[1].split(":")) for p in parts]
    assert len(parts) == 2
    # Frames k / 100 s: kept 0..99 and 201..449 (the margin keeps clear of ties).
    assert spans == [(0.0, 1.0), (2.01, 4.5)]  # [start, end) in seconds
    assert [p.num_frames for p in parts] == [100, 249]
    np.testing.assert_array_equal(parts[1].root_positions, m.root_positions[201:450])


@needs_shared
def test_recorded_suite_dictionaries_never_hold_tested_frames(body) -> None:
    """Every dictionary recording of a tested sequence lies outside the sequence's spans
    (by at least the margin), and the varied performances copy no frame, neither of the
    recordings' tested spans nor of the performance as performed."""
    from app.suite import (
        load_suite,
        recorded_dictionary_motions,
        recorded_performance,
        retargeted_sources,
        shared_recordings,
        tested_spans,
    )

    suite = load_suite(REPO / "configs" / "suite.yaml")
    assert suite.recorded_available()
    test = recorded_performance(suite, "S", "M1", 0)
    sources = retargeted_sources(shared_recordings(suite), body.skeleton, suite.dictionary.fps)
    motions = recorded_dictionary_motions(suite, body, test, sources)
    spans = tested_spans(test)
    margin = 1.0 / suite.dictionary.fps
    for m in motions:
        if "(variation)" in m.source:
            continue
        path, _, times = m.source.partition("@")
        if not times:
            assert Path(path).resolve() not in spans
            continue
        a, b = (float(x) for x in times.split(":"))
        for lo, hi in spans.get(Path(path).resolve(), []):
            hi = np.inf if hi is None else hi
            assert b <= lo - margin + 1e-6 or a >= hi + margin - 1e-6, (m.source, lo, hi)
    performed = motion_for(test, body.skeleton, body.hb, Path("."))
    tested = np.concatenate(
        [sources[p].local_rotations[round(a * 60) : round(b * 60)] for p, rs in spans.items() for a, b in rs]
        + [performed.local_rotations, performed.resample(suite.dictionary.fps).local_rotations]
    )
    # The nearest tested frame of each varied one, by the largest rotation component's
    # difference (the root's joint left out): a copy would lie within rounding of one.
    tree = cKDTree(tested[:, 1:].reshape(len(tested), -1))
    for m in motions:
        if "(variation)" in m.source:
            nearest, _ = tree.query(m.local_rotations[:, 1:].reshape(m.num_frames, -1), p=np.inf)
            assert nearest.min() > 1e-6, m.source


def _nearest_deg(performed: Motion, motions: list[Motion], joints: list[int]) -> np.ndarray:
    """(F,) degrees: per performed frame, the smallest over the motions' frames of the
    largest rotation angle between the two frames' local rotations of `joints`."""
    rots = np.concatenate([m.local_rotations[:, joints] for m in motions])
    out = np.empty(performed.num_frames)
    for i, frame in enumerate(performed.local_rotations[:, joints]):
        cos = (np.einsum("jab,njab->nj", frame, rots) - 1.0) / 2.0
        out[i] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max(axis=1).min()
    return out


@needs_shared
def test_recorded_suite_dictionaries_rehearse_the_cross_fades(body) -> None:
    """With `varied: performance` (the default) the cross-fades between a sequence's
    recordings are as near to a dictionary posture as the rest of it; varying only the
    recordings' parts leaves them far off (the failure frames' cause, docs/estimation.md)."""
    from app.suite import (
        load_suite,
        recorded_dictionary_motions,
        recorded_performance,
        retargeted_sources,
        shared_recordings,
    )
    from estimator.skeleton import DEFAULT_POSTURE_JOINTS

    suite = load_suite(REPO / "configs" / "suite.yaml")
    assert suite.dictionary.varied == "performance"
    test = recorded_performance(suite, "S", "M1", 0)
    bvh = test.motion.bvh
    assert bvh is not None and bvh.blend_s > 0
    sources = retargeted_sources(shared_recordings(suite), body.skeleton, suite.dictionary.fps)
    performed = motion_for(test, body.skeleton, body.hb, Path("."))
    fade = cross_fade_frames(bvh, test.stage.fps)
    assert fade.size == performed.num_frames
    assert fade.sum() == (len(bvh.segments) - 1) * round(bvh.blend_s * test.stage.fps)
    names = body.skeleton.names
    joints = [names.index(j) for j in DEFAULT_POSTURE_JOINTS if j != names[0]]

    def nearest(varied: str) -> np.ndarray:
        s = suite.model_copy(update={"dictionary": suite.dictionary.model_copy(update={"varied": varied})})
        return _nearest_deg(performed, recorded_dictionary_motions(s, body, test, sources), joints)

    rehearsal, parts = nearest("performance"), nearest("parts")
    print(  # shown with pytest -s; docs/estimation.md quotes them
        f"largest angle to the nearest dictionary frame, cross-fades / elsewhere (deg): rehearsal "
        f"{rehearsal[fade].max():.1f} / {rehearsal[~fade].max():.1f}, parts {parts[fade].max():.1f} / "
        f"{parts[~fade].max():.1f}"
    )
    # The rest of the performance is near a dictionary posture either way (gains, jitter).
    assert rehearsal[~fade].max() < 12 and parts[~fade].max() < 12
    assert rehearsal[fade].max() <= rehearsal[~fade].max() + 1.0
    assert parts[fade].max() > 2 * parts[~fade].max()
