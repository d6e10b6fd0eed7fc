"""The take-held-out protocol of the benchmark suite (app/held_out.py, app/suite.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pydantic import ValidationError

from app.held_out import HeldOutSuiteConfig, rehearsal_files, show_files
from app.suite import choose_protocol, describe_protocol, load_suite, suite_sequences
from tests.conftest import REPO, SHARED_REHEARSALS, needs_rehearsals

TAKE = re.compile(r"_(\d{3})\.bvh$")


def _config(**changes: object) -> dict[str, object]:
    raw: dict[str, object] = {
        "takes_dir": "/nowhere",
        "scenarios": {"M1": [{"start": [1.0, 0.5], "segments": [{"content": "walk", "take": 9}]}]},
    }
    return raw | changes


def test_a_sequence_that_plays_a_rehearsal_take_is_refused() -> None:
    bad = _config(scenarios={"M1": [{"start": [1.0, 0.5], "segments": [{"content": "walk", "take": 3}]}]})
    with pytest.raises(ValidationError, match=r"M1\[0\]: walk take 3 is not a show take \(9-12\)"):
        HeldOutSuiteConfig.model_validate(bad)


def test_overlapping_take_ranges_are_refused() -> None:
    with pytest.raises(ValidationError, match="overlap"):
        HeldOutSuiteConfig.model_validate(_config(rehearsal_takes=[1, 9]))
    with pytest.raises(ValidationError, match="first to last"):
        HeldOutSuiteConfig.model_validate(_config(show_takes=[12, 9]))


def test_a_missing_rehearsal_take_is_named() -> None:
    cfg = HeldOutSuiteConfig.model_validate(_config())
    with pytest.raises(FileNotFoundError, match=r"rehearsal take /nowhere/dataset-2_walk_normal_001\.bvh is missing"):
        rehearsal_files(cfg)


def test_without_the_takes_the_default_protocol_falls_back_and_says_why(tmp_path: Path) -> None:
    text = (REPO / "configs" / "suite.yaml").read_text()
    (tmp_path / "suite.yaml").write_text(text)  # its data folders, relative to the file, do not exist here
    suite = load_suite(tmp_path / "suite.yaml")
    protocol, why = choose_protocol(suite, None)
    assert protocol == "procedural"
    assert why is not None and "held-out" in why and "varied-copies" in why
    with pytest.raises(ValueError, match=r"protocol held-out: no folder .*rehearsals"):
        choose_protocol(suite, "held-out")


@needs_rehearsals
def test_no_take_is_both_in_a_dictionary_and_in_a_tested_sequence() -> None:
    """What the suite tests (the sequences it renders) and what it builds dictionaries from
    (the rehearsal files) share no file and no take number; every content performed has its
    eight rehearsals."""
    suite = load_suite(REPO / "configs" / "suite.yaml")
    assert suite.held_out is not None and Path(suite.held_out.takes_dir) == SHARED_REHEARSALS.resolve()
    assert choose_protocol(suite, None) == ("held-out", None)
    assert "takes 001-008" in describe_protocol(suite, "held-out")
    tests = suite_sequences(suite, "held-out")
    assert len(tests) == 3 * 4 * 2
    tested = set()
    for t in tests:
        assert t.motion.bvh is not None
        tested |= {Path(seg.path).resolve() for seg in t.motion.bvh.segments}
    assert tested == {p.resolve() for p in show_files(suite.held_out)}
    dictionary = {p.resolve() for p in rehearsal_files(suite.held_out)}
    assert not tested & dictionary
    assert {int(TAKE.search(p.name).group(1)) for p in tested} <= set(range(9, 13))  # type: ignore[union-attr]
    assert {int(TAKE.search(p.name).group(1)) for p in dictionary} == set(range(1, 9))  # type: ignore[union-attr]
    assert len(dictionary) == 9 * 8  # the nine contents are all performed


@needs_rehearsals
def test_every_held_out_sequence_stays_in_its_camera_area(body) -> None:
    """The sequences walk in area 0 of the suite's stage from start to end (a path that left
    it would test the area hand-over, not the posture)."""
    from estimator.synth.scenario import motion_for
    from estimator.synth.stage import build_rig

    suite = load_suite(REPO / "configs" / "suite.yaml")
    area = build_rig(suite.stage.spec()).areas[0]
    for t in suite_sequences(suite, "held-out")[:8]:  # one subject: the paths do not depend on the body much
        root = motion_for(t, body.skeleton, body.hb, Path(".")).root_positions
        assert area.x_range[0] < root[:, 0].min() and root[:, 0].max() < area.x_range[1], t.name
        assert area.z_range[0] < root[:, 2].min() and root[:, 2].max() < area.z_range[1], t.name
        assert root.shape[0] >= 5.5 * suite.stage.fps, t.name
