from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from estimator.bvh import BvhError, guess_unit, motion_from_rotations, read_bvh, write_bvh
from tests.conftest import needs_shared, shared_bvh_files

SIMPLE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Chest
  {
    OFFSET 0 20 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
  JOINT Leg
  {
    OFFSET 10 -5 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
1 90 2 90 0 0 0 0 0 12 -6 0 0 0 0
0 90 0 0 90 0 90 0 0 10 -5 0 0 0 90
"""


def test_simple_fk_by_hand(tmp_path: Path) -> None:
    p = tmp_path / "s.bvh"
    p.write_text(SIMPLE)
    m = read_bvh(p, unit="cm")
    assert m.names == ("Hips", "Chest", "Leg")
    _, P = m.forward_kinematics()
    # Frame 0: root at (1, 90, 2) cm, yawed 90 deg about Y: the leg offset (12, -6, 0)
    # (its position channels replace the OFFSET) turns into (0, -6, -12).
    np.testing.assert_allclose(P[0, 0], [0.01, 0.90, 0.02], atol=1e-12)
    np.testing.assert_allclose(P[0, 1], [0.01, 1.10, 0.02], atol=1e-12)
    np.testing.assert_allclose(P[0, 2], [0.01, 0.84, 0.02 - 0.12], atol=1e-12)
    # Frame 1: root pitched 90 deg about X: chest offset (0, 20, 0) points along +Z.
    np.testing.assert_allclose(P[1, 1], [0.0, 0.90, 0.20], atol=1e-12)


def test_write_read_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "s.bvh"
    p.write_text(SIMPLE)
    m = read_bvh(p, unit="cm")
    G, P = m.forward_kinematics()
    out = tmp_path / "w.bvh"
    write_bvh(m, out)
    m2 = read_bvh(out, unit="cm")
    G2, P2 = m2.forward_kinematics()
    np.testing.assert_allclose(P2, P, atol=1e-8)
    np.testing.assert_allclose(G2, G, atol=1e-8)


def test_motion_from_rotations_round_trip(tmp_path: Path, body) -> None:
    from scipy.spatial.transform import Rotation

    from estimator.skeleton import forward_kinematics

    rng = np.random.default_rng(0)
    J = body.skeleton.num_joints
    R = Rotation.from_rotvec(rng.normal(0, 0.5, (5 * J, 3))).as_matrix().reshape(5, J, 3, 3)
    root = rng.normal(0, 1, (5, 3))
    out = tmp_path / "rig.bvh"
    write_bvh(motion_from_rotations(body.skeleton, R, root, 0.01), out)
    back = read_bvh(out, unit="m")
    _, P_expected = forward_kinematics(body.skeleton, R, root)
    _, P = back.forward_kinematics()
    np.testing.assert_allclose(P, P_expected, atol=1e-5)


@pytest.mark.parametrize(
    "text, message",
    [
        ("HIERARCHY\nROOT A\n{\n OFFSET 0 0\n}", "expected a number"),
        (SIMPLE.replace("Frames: 2", "Frames: 3"), "header says 3 frames"),
        (SIMPLE.replace("Zrotation Xrotation Yrotation", "Wrotation Xrotation Yrotation"), "unknown channel"),
        (SIMPLE.replace("MOTION", "MOTOIN"), "expected 'MOTION'"),
        ("", "unexpected end of file"),
    ],
)
def test_bad_files_name_the_problem(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    with pytest.raises(BvhError, match=message) as info:
        read_bvh(p, unit="cm")
    assert str(p) in str(info.value)


@needs_shared
@pytest.mark.parametrize("path", shared_bvh_files(), ids=lambda p: p.name)
def test_fk_matches_bvhio(path: Path) -> None:
    """Our FK equals the independent bvhio parser's within 1e-6 relative (of the
    skeleton's extent), on every 5th frame and the last of every shared file."""
    import bvhio

    m = read_bvh(path)
    _, P = m.forward_kinematics()
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    frames = sorted(set(range(0, m.num_frames, 5)) | {m.num_frames - 1})
    worst = 0.0
    for f in frames:
        root.loadPose(f)
        ours = P[f]
        theirs = np.array([np.array(j.PositionWorld) for j, _, _ in layout]) * m.unit_m
        order = [m.names.index(j.Name) for j, _, _ in layout]
        extent = np.abs(theirs).max()
        worst = max(worst, float(np.abs(ours[order] - theirs).max() / extent))
    assert worst < 1e-6


@needs_shared
def test_units_are_guessed() -> None:
    units = {p.parent.name: read_bvh(p).unit_m for p in shared_bvh_files()}
    assert units["cmu"] == pytest.approx(0.0254 / 0.45)
    assert units["bandai-namco-1"] == pytest.approx(0.01)


def test_guess_unit_metres() -> None:
    offsets = np.array([[0, 0.9, 0], [0, 0.5, 0], [0, 0.3, 0], [0.1, 0, 0], [0, -0.45, 0], [0, -0.45, 0]])
    assert guess_unit(offsets, [-1, 0, 1, 0, 3, 4]) == "m"
