"""The live show runs the estimator that was measured: its profile, the scheduler of
`vfs estimate`, the latency rule and the posture rate that degrades before frame sets are
skipped (app/console/show.py, app/schedule.py, app/profiles.py)."""

from __future__ import annotations

import gc
import json
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.console.console import Console
from app.console.settings import Settings
from app.profiles import load_profile, profile_names
from app.schedule import PostureRate
from estimator.posture.fit import PostureFitter
from tests.conftest import needs_gl
from tests.console_env import Stage, console_client, estimate_records


def test_posture_rate_degrades_when_the_fit_is_slow_and_recovers() -> None:
    """At 100 fps, posture frames of 25 ms and carried frames of 3 ms do not fit on every
    frame (28 ms) nor every 2nd (14 ms), but every 4th (8.5 ms): the rate climbs to 4 and
    stays; when posture frames cost 5 ms again it comes down to every frame."""
    rate = PostureRate(target=1, period_s=0.01, settle_frames=20)
    seen = []
    for i in range(400):
        every = rate.every
        posture = i % every == 0
        seen.append(rate.update(0.025 if posture else 0.003, posture, 0.004, 0.02))
    assert rate.every == 4 and 2 in seen and rate.changes == 2
    assert rate.ahead == 3  # the sets of 30 ms observed ahead, through a long posture frame
    assert PostureRate(target=1, period_s=0.04).ahead == 1  # at 25 fps, one
    slower = PostureRate(target=1, period_s=0.01, settle_frames=20)
    for i in range(400):
        posture = i % slower.every == 0
        slower.update(0.045 if posture else 0.003, posture, 0.004, 0.02)
    assert slower.every == 4  # (45 + 9) / 4 ms does not keep up, and the ceiling holds
    for i in range(400):
        every = rate.every
        rate.update(0.005 if i % every == 0 else 0.003, i % every == 0, 0.004, 0.015)
    assert rate.every == 1 and rate.changes == 4
    # A frame set far behind the cameras moves up at once; the ceiling holds.
    held = PostureRate(target=2, period_s=0.01, ceiling=2)
    assert held.levels == (2,) and held.update(0.05, True, 0.0, 0.5) == 2
    assert PostureRate(target=1, period_s=0.01).update(0.001, True, 0.0, 0.2) == 2
    with pytest.raises(ValueError, match="target >= 1"):
        PostureRate(target=0, period_s=0.01)


def test_the_shipped_profiles_are_listed_and_load() -> None:
    assert {"paper", "best"} <= set(profile_names())
    best = load_profile("best")
    assert best.version >= 1 and best.description and best.config.beyond.blend_candidates > 0
    assert load_profile("paper").config.beyond.blend_candidates == 0


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


def _client(tmp_path: Path, stage: Stage) -> tuple[TestClient, Console]:
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    return console_client(console), console


def _wait(pred, timeout_s: float = 60.0, what: str = "condition") -> None:  # type: ignore[no-untyped-def]
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"{what} not reached within {timeout_s} s")


@needs_gl
@pytest.mark.parametrize("profile", ["paper", "best"])
def test_a_show_runs_the_profile_it_was_given_and_says_so(tmp_path: Path, stage: Stage, profile: str) -> None:
    client, _ = _client(tmp_path, stage)
    with client:
        assert {p["name"] for p in client.get("/api/profiles").json()} >= {"paper", "best"}
        spec = stage.show_spec(loop=True, every=4) | {"profile": profile}
        show = client.post("/api/shows", json=spec).json()
        expected = load_profile(profile)
        assert show["config"]["profile"] == profile and show["config"]["profile_version"] == expected.version
        assert show["config"]["config"] == expected.config.model_dump(mode="json")  # stored with its settings
        started = client.post(f"/api/shows/{show['id']}/start").json()
        # Warm start: progress while starting, with steps in order and percents that only
        # grow; the show says it runs only after the warm-up.
        seen = [started["live"]["starting"]]
        assert started["state"] == "starting" and seen[0] is not None and seen[0]["percent"] < 100
        while (live := client.get(f"/api/shows/{show['id']}").json()["live"])["state"] == "starting":
            if live["starting"] != seen[-1]:
                seen.append(live["starting"])
            time.sleep(0.02)
        percents = [s["percent"] for s in seen]
        assert percents == sorted(percents) and any(s["step"].startswith("warming up") for s in seen), seen
        assert live["starting"] is None
        _wait(lambda: client.get(f"/api/shows/{show['id']}").json()["frames"] > 60, what="60 estimated frames")
        live = client.get(f"/api/shows/{show['id']}").json()["live"]
        assert live["first_frame_s"] > 0
        assert live["profile"] == {"name": profile, "version": expected.version}
        assert live["posture_every_target"] == 4 and live["plan"] in ("process", "thread", "inline")
        assert gc.get_freeze_count() > 0  # what the show set up is out of the collector's reach
        client.post(f"/api/shows/{show['id']}/stop")
        assert gc.get_freeze_count() == 0  # and given back once it stopped
        lines = client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()
        records = [json.loads(line) for line in lines]
        assert all(r["posture_every"] >= 4 for r in records)
        # The best profile's estimates carry postures beyond the dictionary's; the paper's never.
        beyond = [r for r in records if r["posture_estimated"] and r["rotations"]]
        assert beyond, "no posture was estimated"


@needs_gl
def test_bad_profiles_and_configs_are_refused_naming_the_field_and_nothing_is_stored(
    tmp_path: Path, stage: Stage
) -> None:
    client, _ = _client(tmp_path, stage)
    with client:
        spec = stage.show_spec()
        r = client.post("/api/shows", json=spec | {"profile": "fastest"})
        assert r.status_code == 422 and r.json()["detail"].startswith("profile: no profile named 'fastest'")
        r = client.post("/api/shows", json=spec | {"config": {"search": {"n_candidates": 0}}})
        assert r.status_code == 422
        assert r.json()["field"] == "config.search.n_candidates" and r.json()["detail"].startswith("config.search")
        r = client.post("/api/shows", json=spec | {"config": {"search": {"blend_candidates": 5}}})
        assert r.status_code == 422 and "beyond.blend_candidates" in r.json()["detail"]
        # A value that is not a finite number is named, not echoed (NaN is no JSON).
        r = client.post("/api/shows", content=json.dumps(spec | {"start_heading_deg": float("nan")}),
                        headers={"Content-Type": "application/json"})  # fmt: skip
        assert r.status_code == 422 and r.json()["field"] == "start_heading_deg"
        r = client.get("/api/shows/99999999999999999999")
        assert r.status_code == 422 and r.json()["field"] == "show_id"
        r = client.post("/api/shows", json=spec | {"profile": "paper", "config": {}})
        assert r.status_code == 422 and "not both" in r.json()["detail"]
        assert client.get("/api/shows").json() == []  # nothing stored, nothing started
        # A config body runs as the "custom" profile, stored with its settings.
        show = client.post("/api/shows", json=spec | {"config": {"search": {"similarity": "iou"}}}).json()
        assert show["config"]["profile"] == "custom" and show["config"]["config"]["search"]["similarity"] == "iou"


@needs_gl
def test_a_lossless_replay_gives_the_estimates_of_vfs_estimate(tmp_path: Path, stage: Stage, body) -> None:
    """The footage replayed through the console (every frame, `lossless`, the best profile,
    posture every 2nd frame) gives the records `vfs estimate` writes for the same footage,
    profile and interval, frame for frame."""
    expected = estimate_records(stage, tmp_path / "estimate.jsonl", "best", 2)

    client, _ = _client(tmp_path, stage)
    with client:
        spec = stage.show_spec(loop=False, every=2) | {"profile": "best", "max_posture_every": 2}
        spec["source"]["lossless"] = True
        show = client.post("/api/shows", json=spec).json()
        client.post(f"/api/shows/{show['id']}/start")
        _wait(lambda: client.get(f"/api/shows/{show['id']}").json()["state"] == "stopped", 300, "the end of the replay")
        got = [json.loads(line) for line in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
    assert len(got) == len(expected) > 100
    for a, b in zip(expected, got, strict=True):
        assert {k: v for k, v in a.items() if k != "timings_ms"} == {k: b[k] for k in a if k != "timings_ms"}


@needs_gl
def test_a_slowed_fit_lowers_the_posture_rate_tracking_goes_on_and_the_rate_comes_back(
    tmp_path: Path, stage: Stage, monkeypatch
) -> None:
    """The stage's cameras at 25 fps (40 ms a frame set, so that any machine keeps up
    unslowed). While every posture frame's fit is slowed by 100 ms, the show (asked for
    posture on every frame) raises its interval, to every 2nd and then every 4th frame,
    where it keeps up, and goes on estimating the position of the frame sets; the posture
    frame sets do not wait for those fits past the show's `posture_wait_ms` (35 ms here): the
    fits take effect on later sets, counted in the status, and the records name the frame
    each was fitted to. Once the slowdown ends the interval comes back down to 1. (How many frame sets a show keeps up
    with at the stage's real rate depends on the machine: `make bench-live` measures it.)"""
    slow = {"on": False}
    estimate = PostureFitter.estimate

    def slowed(self, scorer, previous, now):  # type: ignore[no-untyped-def]
        if slow["on"]:
            time.sleep(0.1)
        return estimate(self, scorer, previous, now)

    monkeypatch.setattr(PostureFitter, "estimate", slowed)
    client, console = _client(tmp_path, stage)
    slower = stage.cameras.to_dict()
    for c in slower["cameras"]:
        c["fps"] = 25.0
    console.store.put_camera_set("slow", slower)
    with client:
        spec = stage.show_spec(loop=True, every=1) | {"profile": "paper", "max_posture_every": 4, "camera_set": "slow"}
        spec["posture_wait_ms"] = 35.0
        show = client.post("/api/shows", json=spec).json()
        client.post(f"/api/shows/{show['id']}/start")

        def live() -> dict:
            return client.get(f"/api/shows/{show['id']}").json().get("live") or {}

        _wait(lambda: live().get("frames", 0) > 50, what="50 frames")
        slow["on"] = True
        late_then = live()["late_postures"]
        _wait(lambda: live().get("posture_every") == 4, 30, "the posture interval raised to 4")
        frames_then = live()["frames"]
        time.sleep(1.0)
        assert live()["posture_every"] == 4 and live()["frames"] > frames_then, "frame sets must go on"
        assert live()["late_postures"] > late_then
        slow["on"] = False
        _wait(lambda: live().get("posture_every") == 1, 30, "the posture interval back to 1")
        client.post(f"/api/shows/{show['id']}/stop")
        records = [json.loads(x) for x in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
    rates = [r["posture_every"] for r in records]
    assert rates[-1] == 1 and rates.index(2) < rates.index(4), "every 2nd before every 4th"
    slowed_part = [r for r in records if r["posture_every"] == 4]
    assert np.mean([r["position"] is not None for r in slowed_part]) > 0.9
    late = [r for r in slowed_part if r["posture_estimated"] and r["posture_frame"] < r["frame"]]
    # Each was fitted to a frame set that went out before it with an earlier fit's posture.
    by_frame = {r["frame"]: r for r in records}
    assert late and all(by_frame[r["posture_frame"]]["posture_frame"] < r["posture_frame"] for r in late)
