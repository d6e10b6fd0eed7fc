from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from estimator.bvh import read_bvh
from estimator.retarget import BUILTIN_MAPS, bone_anchors, detect_map, load_joint_map, retarget
from estimator.skeleton import forward_kinematics
from tests.conftest import needs_shared, shared_bvh_files


@needs_shared
@pytest.mark.parametrize("path", shared_bvh_files(), ids=lambda p: p.name)
def test_bone_directions_follow_the_source(path: Path, body) -> None:
    """After retargeting, each rig bone points the way its source bone points: mean angle
    over all bones and all frames < 5 degrees."""
    src = read_bvh(path)
    motion = retarget(src, body.skeleton)
    _, Ps = src.forward_kinematics()
    rig = body.skeleton
    _, Pt = forward_kinematics(rig, motion.local_rotations, motion.root_positions)
    jm = BUILTIN_MAPS[detect_map(src.names)]
    mapped = {rig.index(k): src.names.index(v) for k, v in jm.items()}
    errors = []
    for j, children in bone_anchors(rig, mapped, Ps[0]).items():
        for c in children:
            u = Pt[:, c] - Pt[:, j]
            v = Ps[:, mapped[c]] - Ps[:, mapped[j]]
            cos = np.sum(u * v, axis=1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
            errors.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    all_err = np.concatenate(errors)
    assert len(errors) >= 15
    assert all_err.mean() < 5.0
    # Feet end up on the floor, hips at about the rig's height.
    assert abs(np.median(motion.root_positions[:, 1]) - body.hb) < 0.15


def test_detect_map_styles() -> None:
    assert detect_map(("Hips", "LHipJoint", "LeftHip", "lowerback")) == "cmu-3dsmax"
    assert detect_map(("Hips", "LHipJoint", "LeftUpLeg", "LowerBack")) == "cmu-motionbuilder"
    assert detect_map(("joint_Root", "Hips", "UpperLeg_L")) == "bandai-namco"
    with pytest.raises(ValueError, match="no built-in joint map"):
        detect_map(("root", "thigh"))


def test_user_joint_map(tmp_path: Path) -> None:
    p = tmp_path / "map.yaml"
    p.write_text("map:\n  Hips: pelvis\n  LeftUpLeg: l_thigh\n")
    assert load_joint_map(p) == {"Hips": "pelvis", "LeftUpLeg": "l_thigh"}
    p.write_text("- a\n- b\n")
    with pytest.raises(ValueError, match="mapping of rig joint"):
        load_joint_map(p)


def test_resample_keeps_duration(body) -> None:
    from estimator.synth.choreography import default_runway, generate

    m = generate(default_runway(), body.skeleton, body.hb, 100.0)
    r = m.resample(30.0)
    assert abs(r.num_frames / 30.0 - m.num_frames / 100.0) < 0.05
    np.testing.assert_allclose(r.root_positions[0], m.root_positions[0])
