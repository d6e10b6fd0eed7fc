"""The show spread over machines (app/cluster/): what a camera worker sends, the same
estimates as one process on the six-camera runway, and the faults (a camera worker or the
fitter killed mid-show). The Ray tests run a local cluster of two simulated nodes
(`ray.cluster_utils.Cluster`) with the cameras pinned to them."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.cluster.payload import CameraResult, camera_result, observation_of
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet, Observation, same_estimates
from estimator.tracking import TrackState
from tests.conftest import needs_gl
from tests.console_env import Stage

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install '.[cluster]')")

from app.cluster.runner import ClusterPipeline, FrameRequest  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
RUNWAY_PIECE = REPO / "configs" / "scenarios" / "runway_6cams_handover.yaml"


def _observation(mask: np.ndarray) -> Observation:
    state = TrackState(True, np.array([3.0, 4.0]), (1.0, 2.0, 5.0, 6.0), np.array([0.5, 0.0]), 12, np.ones((12, 2)))
    return Observation(
        FrameSet(7, 0.07, {}), {"c": mask}, {"c": mask}, {"c": state}, {"c": np.array([1.0, -1.0])}, {"foreground": 2.0}
    )


def test_a_camera_result_carries_the_silhouette_in_its_box_and_no_tracked_points() -> None:
    mask = np.zeros((120, 160), bool)
    mask[30:90, 70:95] = True
    mask[50, 60] = True
    r = camera_result(_observation(mask), "c", done_ts=1.0)
    assert r.mask_box == (60, 30, 95, 90)
    assert np.array_equal(r.mask(), mask)
    assert r.state.points_px is None and r.state.num_points == 12
    assert r.payload_bytes < 400  # the box's bits (35 x 60 / 8) and the tracker's numbers
    empty = camera_result(_observation(np.zeros((120, 160), bool)), "c", done_ts=1.0)
    assert empty.mask_box == (0, 0, 0, 0) and not empty.mask().any()
    obs = observation_of(7, 0.07, [r])
    assert np.array_equal(obs.matching_masks["c"], mask) and obs.started["c"].tolist() == [1.0, -1.0]
    with pytest.raises(ValueError, match="sent frame 7 for frame set 8"):
        observation_of(8, 0.08, [r])
    with pytest.raises(ValueError, match="mask_bits must be"):
        CameraResult("c", 7, 0.07, np.zeros(3, np.uint8), (120, 160), (60, 30, 95, 90), r.state, None, {}, 1.0)


@dataclass(frozen=True)
class Runway:
    body: Body
    dictionary: PostureDictionary
    cameras: CameraSet
    config: EstimatorConfig
    backgrounds: dict[str, list[np.ndarray]]
    frames: dict[str, list[np.ndarray]]
    footage: dict[str, Path]
    reference: list[Estimate]

    @property
    def count(self) -> int:
        return len(self.frames[self.cameras.names[0]])

    def frame_sets(self) -> Iterator[FrameRequest]:
        """Every frame set with its images, as the console sends a live show's."""
        names = self.cameras.names
        return (FrameRequest(k, k / 100.0, 0.0, {n: self.frames[n][k] for n in names}) for k in range(self.count))


@pytest.fixture(scope="module")
def runway(body: Body) -> Runway:
    """The six-camera runway piece (a walk from area 0 into area 1), its dictionary from
    rehearsals, and the single-process pipeline's estimates of every frame set."""
    from app.cluster.runway import runway_stage
    from app.console.settings import get_settings
    from app.profiles import load_profile
    from app.video import VIDEO_EXT, read_frames
    from estimator.pipeline import Pipeline

    stage = runway_stage(get_settings().cache_dir, RUNWAY_PIECE)  # rendered once per machine
    dictionary = PostureDictionary.load(stage.dictionary_path)
    # Half the cameras wired to each simulated node, as a crew would write it in the camera set.
    cameras = CameraSet(
        tuple(replace(c, node="node_a" if i % 2 == 0 else "node_b") for i, c in enumerate(stage.cameras.cameras)),
        stage.cameras.areas,
    )
    config = load_profile("paper").config
    f = stage.footage
    backgrounds = {
        n: read_frames(f / f"background_{n}{VIDEO_EXT}", config.silhouette.background_frames) for n in cameras.names
    }
    frames = {n: read_frames(f / f"{n}{VIDEO_EXT}") for n in cameras.names}
    pipe = Pipeline(body, dictionary, cameras, config, backgrounds)
    reference = [
        pipe.update(FrameSet(k, k / 100.0, {n: frames[n][k] for n in cameras.names}))
        for k in range(len(frames["cam0"]))
    ]
    footage = {n: f / f"{n}{VIDEO_EXT}" for n in cameras.names}
    return Runway(body, dictionary, cameras, config, backgrounds, frames, footage, reference)


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[Any]:
    """A local Ray cluster of two simulated nodes, "node_a" (the head) and "node_b"."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "resources": {"node_a": 1}})
    cluster.add_node(num_cpus=1, resources={"node_b": 1})
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


@needs_gl
def test_the_cluster_gives_the_single_process_estimates_on_the_runway(runway: Runway, ray_cluster: Any) -> None:
    """Six camera workers over two nodes (each camera on the node the camera set names) and a
    fitter: every frame set's estimate equals the single-process pipeline's, hand-over from
    area 0 to area 1 included, and a camera-frame costs about a kB."""
    with ClusterPipeline(
        runway.body,
        runway.dictionary,
        runway.cameras,
        runway.config,
        runway.backgrounds,
        None,  # the images go with each frame set
        camera_wait_s=None,
        fitter_node="node_b",
    ) as cp:
        placed = cp.placement()
        got = list(cp.estimates(runway.frame_sets()))
    assert placed == {c.name: [c.node] for c in runway.cameras.cameras} | {"fitter": ["node_b"]}
    assert [g.frame for g in got] == list(range(runway.count))
    assert all(g.estimate is not None and not g.missing for g in got)
    differ = [g.frame for g, r in zip(got, runway.reference, strict=True) if not same_estimates(g.estimate, r)]  # type: ignore[arg-type]
    assert differ == []
    areas = [r.area for r in runway.reference]
    assert "area0" in areas and "area1" in areas and areas.index("area1") > areas.index("area0")
    per_camera = np.mean([g.payload_bytes for g in got]) / len(runway.cameras.cameras)
    assert 0 < per_camera < 4000


@needs_gl
def test_a_killed_camera_worker_is_back_within_two_seconds_and_the_show_goes_on(
    runway: Runway, ray_cluster: Any
) -> None:
    # Every camera waited for, so that cam1 is missing only while its worker is gone.
    with ClusterPipeline(
        runway.body,
        runway.dictionary,
        runway.cameras,
        runway.config,
        runway.backgrounds,
        runway.footage,
        camera_wait_s=None,
    ) as cp:
        pid = cp.worker_pids()["cam1"]
        killed_at: float | None = None
        frames = []
        for g in cp.estimates(_paced(runway.count, 20.0)):
            if g.frame == 30:
                os.kill(pid, signal.SIGKILL)
                killed_at = time.time()
            frames.append((g, time.time()))
        new_pid = cp.worker_pids()["cam1"]
    assert new_pid != pid
    assert all(g.estimate is not None for g, _ in frames)  # the show never stopped
    without = [g.frame for g, _ in frames if "cam1" in g.missing]
    assert without and min(without) >= 30
    # Back: the first frame set captured after the kill that has cam1's result again.
    back = next(g for g, _ in frames if g.frame > max(without))
    assert killed_at is not None
    assert back.capture_ts - killed_at < 2.0, f"cam1 back {back.capture_ts - killed_at:.2f} s after the kill"
    # While cam1 was down she was located from the cameras left (area 1's pair sees her too).
    located = [g.estimate.area for g, _ in frames if g.frame in without]  # type: ignore[union-attr]
    assert located and all(a is not None for a in located), located


@needs_gl
def test_a_killed_fitter_restarts_with_a_reinitialisation(runway: Runway, ray_cluster: Any) -> None:
    with ClusterPipeline(
        runway.body, runway.dictionary, runway.cameras, runway.config, runway.backgrounds, runway.footage
    ) as cp:
        pid = cp.fitter_pid()
        out = []
        killed_at = 0.0
        for g in cp.estimates(_paced(runway.count, 20.0)):
            if g.frame == 30:
                os.kill(pid, signal.SIGKILL)
                killed_at = time.time()
            out.append((g, time.time()))
        assert cp.fitter_pid() != pid
    lost = [g.frame for g, _ in out if g.estimate is None]
    restarted = [g.frame for g, _ in out if g.fitter_restarted and g.estimate is not None]
    assert lost and restarted and restarted[0] == max(lost) + 1
    # No gap in the motion longer than the restart: the frame sets lost (those in flight
    # when it died, and those sent before its death was known) span less time than it took
    # from the kill to the new fitter's first estimate; those sent later waited for it.
    restart_s = next(at for g, at in out if g.frame == restarted[0]) - killed_at
    gap_s = (max(lost) - min(lost) + 1) / 20.0
    assert 0 < gap_s < restart_s, (lost, restart_s)
    assert [g.frame for g, _ in out] == list(range(runway.count))  # every frame set accounted for
    # The first estimate after the restart starts afresh: it is a posture frame.
    first = next(g for g, _ in out if g.frame == restarted[0])
    assert first.estimate is not None and first.estimate.posture_estimated


def _paced(count: int, fps: float) -> Iterator[FrameRequest]:
    """Frame sets captured at `fps` (a show's clock)."""
    start = time.time() + 0.1
    return (FrameRequest(k, k / 100.0, start + k / fps) for k in range(count))


@needs_gl
def test_a_console_show_on_the_cluster_gives_the_estimates_of_vfs_estimate(
    tmp_path: Path, console_stage: Stage, ray_cluster: Any
) -> None:
    """`vfs serve --cluster`: a show replayed through the console with its camera workers and
    fitter on the cluster (every frame, `lossless`) stores the records `vfs estimate` writes
    for the same footage, profile and posture interval, and says it ran on the cluster."""
    from app.console.console import Console
    from app.console.settings import Settings
    from tests.console_env import console_client, estimate_records

    expected = estimate_records(console_stage, tmp_path / "estimate.jsonl", "paper", 2)
    console = Console(Settings(data_dir=tmp_path / "data", cluster="auto"))
    console_stage.register(console.store)
    with console_client(console) as client:
        spec = console_stage.show_spec(loop=False, every=2) | {"profile": "paper", "max_posture_every": 2}
        spec["source"]["lossless"] = True
        show = client.post("/api/shows", json=spec).json()
        client.post(f"/api/shows/{show['id']}/start")
        deadline = time.time() + 300
        seen_live: dict[str, Any] = {}
        while (now := client.get(f"/api/shows/{show['id']}").json())["state"] not in ("stopped", "failed"):
            assert time.time() < deadline, "the replay did not end within 300 s"
            if now.get("live") and now["live"]["state"] == "running":
                seen_live = now["live"]  # what the dashboard reads while it runs
            time.sleep(0.2)
        final = client.get(f"/api/shows/{show['id']}").json()
        got = [json.loads(line) for line in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
    assert final["state"] == "stopped", final.get("error")
    assert seen_live["plan"] == "cluster" and seen_live["cluster"]["address"] == "auto"
    assert final["stats"]["plan"] == "cluster" and final["stats"]["cluster"]["fitter_restarts"] == []
    assert len(got) == len(expected) > 100
    for a, b in zip(expected, got, strict=True):
        assert {k: v for k, v in a.items() if k != "timings_ms"} == {k: b[k] for k in a if k != "timings_ms"}


@needs_gl
def test_a_node_that_leaves_takes_its_cameras_and_the_show_goes_on(runway: Runway, ray_cluster: Any) -> None:
    """Area 2's cameras (cam4, cam5) wired to a third machine that leaves mid-show: their
    workers go with it, the fit goes on with the cameras left, every frame set is estimated."""
    node_c = ray_cluster.add_node(num_cpus=1, resources={"node_c": 1})
    ray_cluster.wait_for_nodes()
    cams = CameraSet(
        tuple(replace(c, node="node_c") if c.name in ("cam4", "cam5") else c for c in runway.cameras.cameras),
        runway.cameras.areas,
    )
    # Every camera waited for, so that a camera is missing only where its worker is gone; the
    # fitter on the head (a fitter on the machine that leaves restarts elsewhere, as above).
    with ClusterPipeline(
        runway.body,
        runway.dictionary,
        cams,
        runway.config,
        runway.backgrounds,
        runway.footage,
        camera_wait_s=None,
        fitter_node="node_a",
    ) as cp:
        assert cp.placement()["cam4"] == ["node_c"]
        got = []
        for g in cp.estimates(_paced(runway.count, 20.0)):
            if g.frame == 30:
                ray_cluster.remove_node(node_c)
            got.append(g)
    assert [g.frame for g in got] == list(range(runway.count))
    assert all(g.estimate is not None for g in got)
    gone = [g.frame for g in got if {"cam4", "cam5"} <= set(g.missing)]
    assert gone and gone[-1] == runway.count - 1  # they stay gone with their machine
    others = [(g.frame, g.missing) for g in got if not set(g.missing) <= {"cam4", "cam5"}]
    assert others == []  # nobody else is missing
    after = [g.estimate for g in got if g.frame > gone[0]]
    assert all(e is not None and e.area is not None for e in after)  # she is still located


@needs_gl
def test_live_cameras_are_captured_on_their_workers_and_estimated_as_one_process_would(
    runway: Runway, ray_cluster: Any
) -> None:
    """Area 0's pair as live cameras opened by their workers (each on its own simulated
    node; the "device" is the camera's footage, which a live source reads as fast as it
    delivers): the console assembles the frame sets from the workers' word of each capture,
    names each camera's frame, and no image travels but previews. Every frame set's estimate
    equals the single-process pipeline's on the same frames."""
    from app.console.sources import FrameSetAssembler
    from estimator.pipeline import Pipeline

    cams = runway.cameras.subset(["cam0", "cam1"])
    backgrounds = {n: runway.backgrounds[n] for n in cams.names}
    count = runway.count
    with ClusterPipeline(
        runway.body,
        runway.dictionary,
        cams,
        runway.config,
        backgrounds,
        None,
        camera_wait_s=None,
        live={n: str(runway.footage[n]) for n in cams.names},
        queue_size=count + 8,  # every frame kept: the file delivers faster than the fit takes them
    ) as cp:
        assert cp.placement() == {"cam0": ["node_a"], "cam1": ["node_b"], "fitter": cp.placement()["fitter"]}
        # Pairs in capture order: the "cameras" are files read as fast as they decode.
        assembler = FrameSetAssembler(cp.captures, tolerance_s=60.0)
        for cap in cp.captures.values():
            cap.start()
        sets = []

        def requests() -> Iterator[FrameRequest]:
            while (got := assembler.next(timeout_s=30.0)) is not None:
                sets.append(got)
                yield FrameRequest(got.frame_set.frame, got.frame_set.t, time.time(), None, got.captures)

        out = list(cp.estimates(requests()))
        previews = {n: c.newest_preview() for n, c in cp.captures.items()}
        ended = {n: c.stats.error for n, c in cp.captures.items()}
    assert len(out) == len(sets) == count  # every frame of both, in pairs
    assert all(not s.frame_set.images for s in sets)  # the console never held an image
    assert [s.captures for s in sets] == [{"cam0": (0, k), "cam1": (0, k)} for k in range(count)]
    assert all(g.estimate is not None and not g.missing for g in out)
    assert all(e is not None and "stopped delivering" in e for e in ended.values())  # the files ended
    pipe = Pipeline(runway.body, runway.dictionary, cams, runway.config, backgrounds)
    for g, s in zip(out, sets, strict=True):
        fs = s.frame_set
        images = {n: runway.frames[n][s.captures[n][1]] for n in cams.names}
        ref = pipe.update(FrameSet(fs.frame, fs.t, images))
        assert same_estimates(g.estimate, ref), f"frame set {fs.frame} differs"  # type: ignore[arg-type]
    # Previews of observed frames came back for the overlays.
    for n, got in previews.items():
        assert got is not None, f"no preview of {n}"
        frame, img = got
        assert img.shape == runway.frames[n][0].shape and 0 <= frame < count


@needs_gl
def test_a_live_camera_that_does_not_open_on_its_machine_stops_the_start_with_the_reason(
    runway: Runway, ray_cluster: Any, tmp_path: Path
) -> None:
    cams = runway.cameras.subset(["cam0", "cam1"])
    with pytest.raises(
        RuntimeError, match=r"^camera cam1's worker could not start: cannot open live camera .*nowhere\.mkv'"
    ):
        ClusterPipeline(
            runway.body,
            runway.dictionary,
            cams,
            runway.config,
            {"cam0": runway.backgrounds["cam0"]},
            live={"cam0": str(runway.footage["cam0"]), "cam1": str(tmp_path / "nowhere.mkv")},
        )


@needs_gl
def test_a_live_show_on_the_cluster_captures_each_camera_on_its_worker(
    tmp_path: Path, console_stage: Stage, ray_cluster: Any
) -> None:
    """`vfs serve --cluster` with live cameras (IP cameras streaming MJPEG at 100 fps): each
    stream is opened once, by its camera's worker, which also takes the empty stage for its
    background; the console assembles the frame sets, tracks her, stores her motion, and
    draws the overlays on the previews the workers send."""
    from app.console.console import Console
    from app.console.settings import Settings
    from app.ip_cameras import IpCameras
    from app.video import VIDEO_EXT
    from tests.console_env import console_client

    cameras = IpCameras({c: console_stage.footage / f"{c}{VIDEO_EXT}" for c in console_stage.cameras.names})
    console = Console(Settings(data_dir=tmp_path / "data", cluster="auto", live_sources="*"))
    console_stage.register(console.store)
    # Each camera wired to its own machine, as a live camera on a cluster must say.
    rig = console_stage.cameras
    wired = CameraSet(tuple(replace(c, node=f"node_{'ab'[i]}") for i, c in enumerate(rig.cameras)), rig.areas)
    console.store.put_camera_set("test", wired.to_dict())
    try:
        with console_client(console) as client:
            spec = console_stage.show_spec(every=4) | {"profile": "paper"}
            spec["source"] = {"kind": "live", "devices": cameras.urls}
            console.store.put_camera_set("unwired", rig.to_dict())
            unwired = client.post("/api/shows", json=spec | {"camera_set": "unwired"})
            assert unwired.status_code == 422 and "do not say which machine" in unwired.json()["detail"]
            refused = dict(cameras.connections)
            # The setup page's "empty stage", captured on the cameras' machines and kept here as
            # clips, while the cameras see the empty stage (streams of the stage's empty clips).
            with IpCameras({c: console_stage.footage / f"background_{c}{VIDEO_EXT}" for c in rig.names}) as stage:
                empty_source = {"kind": "live", "devices": stage.urls}
                empty = client.post("/api/sources/background", json={"camera_set": "test", "source": empty_source})
                opened_empty = dict(stage.connections)
            assert empty.status_code == 200, empty.text
            kept = empty.json()["source"]["backgrounds"]
            assert sorted(kept) == sorted(empty.json()["snapshots"]) == list(rig.names)
            assert opened_empty == dict.fromkeys(rig.names, 1)
            spec["source"] = {"kind": "live", "devices": cameras.urls, "backgrounds": kept}
            show = client.post("/api/shows", json=spec).json()
            assert client.post(f"/api/shows/{show['id']}/start").status_code == 200
            deadline = time.time() + 240
            live: dict[str, Any] = {}
            while not (live.get("state") == "running" and live.get("frames", 0) > 150):
                assert time.time() < deadline, f"the live show did not run 150 frame sets: {live}"
                now = client.get(f"/api/shows/{show['id']}").json()
                assert now["state"] != "failed", now.get("error") or now.get("live", {}).get("error")
                live = now.get("live") or {}
                time.sleep(0.3)
            overlays = {n: client.get(f"/api/cameras/{n}/frame.jpg") for n in console_stage.cameras.names}
            assert console.runner is not None and console.runner.sources == {}  # no device open here
            running = live
            # kill -9 of cam1's worker: the spare on its machine opens the stream and goes on.
            killed = live["cluster"]["worker_pids"]["cam1"]
            os.kill(killed, signal.SIGKILL)
            deadline = time.time() + 60
            # Back: the spare has taken over (its process in the status), and cam1's frames
            # captured since then are tracked (the state read before would be the dead one's).
            taken_over: int | None = None  # cam1's frames captured when the spare had taken over
            while True:
                live = client.get(f"/api/shows/{show['id']}").json()["live"]
                cam1 = next(c for c in live["cameras"] if c["name"] == "cam1")
                if taken_over is None:
                    if live["cluster"]["camera_failovers"] and live["cluster"]["worker_pids"]["cam1"] != killed:
                        taken_over = cam1["captured"]
                elif cam1["captured"] != taken_over and cam1["state"] == "tracking":
                    break
                assert time.time() < deadline, f"cam1 did not come back: {live}"
                time.sleep(0.2)
            client.post(f"/api/shows/{show['id']}/stop")
            final = client.get(f"/api/shows/{show['id']}").json()
            got = [json.loads(line) for line in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
    finally:
        cameras.close()
    assert final["state"] == "stopped", final.get("error")
    assert running["plan"] == "cluster"
    # Each stream opened by the probe at the show's creation and by its worker (both on the
    # camera's machine), cam1's again by the spare that took it over.
    assert refused == dict.fromkeys(rig.names, 0)
    assert cameras.connections == {"cam0": 2, "cam1": 3}
    assert {c["name"]: c["state"] for c in running["cameras"]} == dict.fromkeys(rig.names, "tracking")
    assert all(c["captured"] > 150 for c in running["cameras"])
    assert [camera for _, camera in live["cluster"]["camera_failovers"]] == ["cam1"]
    assert live["cluster"]["worker_pids"]["cam1"] != running["cluster"]["worker_pids"]["cam1"]
    for n, r in overlays.items():
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg", (n, r.text[:200])
    assert len(got) > 150 and sum(r["position"] is not None for r in got) > 0.9 * len(got)
