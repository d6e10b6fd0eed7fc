"""The pose in the formats renderers read (estimator/humanoid.py, app/console/outputs.py):
the bone map, the frame conversions, and a show sending VMC and Live Link JSON to
receivers built on python-osc and a UDP socket (app/pose_listener.py)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.console.console import Console
from app.console.outputs import OutputTarget, livelink_json, vmc_bundle
from app.console.settings import Settings
from app.pose_listener import listen_livelink, listen_vmc
from estimator.humanoid import (
    HUMANOID_BONES,
    HUMANOID_PARENTS,
    OURS,
    UNITY,
    UNREAL,
    HumanoidRig,
    received_world_positions,
)
from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz
from tests.conftest import needs_gl
from tests.console_env import Stage, console_client, free_port


def _pose(skeleton, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = Rotation.random(skeleton.num_joints, random_state=seed).as_quat(scalar_first=True)
    root = np.array([1.2, 0.9, 2.0])
    _, world = forward_kinematics(skeleton, matrix_from_quat_wxyz(q)[None], root[None])
    return q, root, world[0]


def test_the_bone_map_names_unity_bones_and_keeps_their_hierarchy(body) -> None:
    rig = HumanoidRig.of(body.skeleton)
    assert set(HUMANOID_BONES) <= set(body.skeleton.names) and len(rig.names) == len(set(rig.names)) == 28
    for name, parent in zip(rig.names, rig.parents, strict=True):
        assert HUMANOID_PARENTS[name] == (None if parent < 0 else rig.names[parent])
    left_out = set(body.skeleton.names) - set(HUMANOID_BONES)
    assert left_out == {"LHipJoint", "RHipJoint", "Neck1"}
    with pytest.raises(ValueError, match="not joints"):
        HumanoidRig.of(body.skeleton, {"Hips": "Hips", "Elbow": "LeftLowerArm"})


@pytest.mark.parametrize("frame", [OURS, UNITY, UNREAL], ids=lambda f: f.name)
def test_local_transforms_chain_back_to_every_carried_joint(body, frame) -> None:
    rig = HumanoidRig.of(body.skeleton)
    q, root, world = _pose(body.skeleton)
    positions, rotations = rig.local_transforms(body.skeleton, q, root, frame)
    back = rig.world_positions(positions.astype(np.float32), rotations.astype(np.float32), frame)
    np.testing.assert_allclose(back, world[rig.joints], atol=1e-5)
    bones = {n: (p, r) for n, p, r in zip(rig.names, positions, rotations, strict=True)}
    rebuilt = received_world_positions(bones, frame)
    np.testing.assert_allclose(np.array([rebuilt[n] for n in rig.names]), world[rig.joints], atol=1e-9)


def test_the_frame_conversions_worked_example(body) -> None:
    """The worked example of docs/stream.md: standing in the rest posture at (1, 0.9, 2) m,
    turned 90 degrees to face +X (her left at -Z). Unity: the hips at (-1, 0.9, 2) m facing
    -X; Unreal: at (200, -100, 90) cm facing -Y."""
    rig = HumanoidRig.of(body.skeleton)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (body.skeleton.num_joints, 1))
    q[0] = Rotation.from_euler("y", 90, degrees=True).as_quat(scalar_first=True)
    root = np.array([1.0, 0.9, 2.0])
    for frame, where, facing in ((UNITY, [-1.0, 0.9, 2.0], [-1, 0, 0]), (UNREAL, [200.0, -100.0, 90.0], [0, -1, 0])):
        p, r = rig.local_transforms(body.skeleton, q, root, frame)
        np.testing.assert_allclose(p[0], where, atol=1e-9)
        forward_ours = frame.axes @ np.array([0.0, 0.0, 1.0])  # the body's forward, in the target's axes
        R = matrix_from_quat_wxyz(r[0])
        np.testing.assert_allclose(R @ forward_ours, facing, atol=1e-9)


def test_a_bad_target_is_refused_with_its_field() -> None:
    with pytest.raises(ValueError, match="neither an IP address nor a host name"):
        OutputTarget.parse("vmc", "not a host:39539")
    with pytest.raises(ValueError, match="less than or equal to 65535"):
        OutputTarget.parse("livelink", "127.0.0.1:70000")
    assert OutputTarget.parse("vmc", "stage-pc.local").port == 39539
    assert OutputTarget.parse("livelink", "[::1]:1234").host == "::1"


def test_vmc_and_livelink_messages_decode_with_their_libraries(body) -> None:
    """What goes on the wire decodes with python-osc and json into the same bones."""
    from pythonosc.osc_bundle import OscBundle

    rig = HumanoidRig.of(body.skeleton)
    q, root, world = _pose(body.skeleton, 4)
    bundle = OscBundle(vmc_bundle(rig, body.skeleton, q, root, 1.5))
    messages = [m for m in bundle]
    addresses = [m.address for m in messages]
    assert addresses[0] == "/VMC/Ext/Root/Pos" and addresses[-1] == "/VMC/Ext/T"
    assert addresses.count("/VMC/Ext/Bone/Pos") == 28 and messages[-1].params == [1.5]
    bones = {
        m.params[0]: (np.array(m.params[1:4]), np.array([m.params[7], *m.params[4:7]]))
        for m in messages
        if m.address == "/VMC/Ext/Bone/Pos"
    }
    rebuilt = received_world_positions(bones, UNITY)
    np.testing.assert_allclose(np.array([rebuilt[n] for n in rig.names]), world[rig.joints], atol=1e-4)
    data = json.loads(livelink_json(rig, body.skeleton, q, root, "vfs", 1.5))
    ll = data["vfs"]["Bone"]
    assert [b["Name"] for b in ll] == list(rig.names) and [b["Parent"] for b in ll] == list(rig.parents)
    assert all(b["Scale"] == [1.0, 1.0, 1.0] for b in ll) and data["vfs"]["Time"] == 1.5


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


@needs_gl
def test_a_show_sends_vmc_and_livelink_that_rebuild_its_joints(tmp_path: Path, stage: Stage) -> None:
    """A replay of the stage (every frame, looping) sends both protocols to receivers on
    loopback; over 200 received frames of each, every carried joint rebuilt from the bones,
    back in our frame, lies within 1 mm of the stored estimate's smoothed joints."""
    vmc_port, ll_port = free_port(), free_port()
    got: dict[str, list] = {"vmc": [], "livelink": []}
    stop = threading.Event()

    def receive(kind: str) -> None:
        def keep(t: float, joints: dict[str, np.ndarray]) -> None:
            got[kind].append((t, joints))

        while not stop.is_set() and len(got[kind]) < 400:
            if kind == "vmc":
                listen_vmc(f"127.0.0.1:{vmc_port}", 1.0, lambda _: None, keep)
            else:
                listen_livelink(f"127.0.0.1:{ll_port}", 1.0, lambda _: None, keep)

    threads = [threading.Thread(target=receive, args=(k,), daemon=True) for k in got]
    for th in threads:
        th.start()
    time.sleep(0.5)
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    with console_client(console) as client:
        spec = stage.show_spec(loop=True, every=4) | {"profile": "paper"}
        spec["source"]["lossless"] = True
        spec["outputs"] = [
            {"protocol": "vmc", "host": "127.0.0.1", "port": vmc_port},
            {"protocol": "livelink", "host": "127.0.0.1", "port": ll_port},
        ]
        show = client.post("/api/shows", json=spec).json()
        client.post(f"/api/shows/{show['id']}/start")
        deadline = time.time() + 240
        while min(len(v) for v in got.values()) < 220 and time.time() < deadline:
            time.sleep(0.2)
        live = client.get(f"/api/shows/{show['id']}").json()["live"]
        client.post(f"/api/shows/{show['id']}/stop")
        records = [json.loads(x) for x in client.get(f"/api/shows/{show['id']}/motion.jsonl").text.splitlines()]
    stop.set()
    assert {o["protocol"] for o in live["outputs"]} == {"vmc", "livelink"}
    # The show stamps each pose with the seconds since its first frame set (frames at 100 fps).
    first = records[0]["capture_ts"] - records[0]["frame"] / 100.0
    by_time = {round(r["capture_ts"] - first, 4): r for r in records if r["smoothed"]["joints"]}
    rig_names = {v: k for k, v in HUMANOID_BONES.items()}
    for kind, frames in got.items():
        assert len(frames) >= 200, (kind, len(frames))
        worst = 0.0
        for t, joints in frames[:200]:
            rec = by_time[round(t, 4)]
            assert len(joints) == 28
            for bone, p in joints.items():
                worst = max(worst, float(np.linalg.norm(p - rec["smoothed"]["joints"][rig_names[bone]])))
        assert worst < 1e-3, (kind, worst)


@needs_gl
def test_bad_targets_are_a_422_naming_the_field_and_nothing_is_saved(tmp_path: Path, stage: Stage) -> None:
    console = Console(Settings(data_dir=tmp_path / "data"))
    stage.register(console.store)
    with console_client(console) as client:
        spec = stage.show_spec()
        for target, field in (
            ({"protocol": "vmc", "host": "no such host!", "port": 39539}, "host"),
            ({"protocol": "vmc", "host": "127.0.0.1", "port": 70000}, "port"),
            ({"protocol": "vmc", "host": "127.0.0.1", "port": 0}, "port"),
            ({"protocol": "osc", "host": "127.0.0.1", "port": 9000}, "protocol"),
        ):
            r = client.post("/api/shows", json=spec | {"outputs": [target]})
            assert r.status_code == 422, target
            assert r.json()["field"] == f"outputs.0.{field}", r.json()
        assert client.get("/api/shows").json() == []


@needs_gl
def test_a_dead_target_does_not_change_the_show_frame_rate(tmp_path: Path, stage: Stage) -> None:
    """A replay of the stage, every frame as fast as the machine estimates them, without a
    target and one with a target nobody listens on: the same frames. The frame rates are
    printed, not asserted (timings are measured in bench/, never pass/fail here): sending
    is UDP from a process of its own, and what the show thread pays per frame is
    bench/pose_stream.py's hand-over figure."""
    rates: dict[bool, list[float]] = {False: [], True: []}
    frames: dict[bool, int] = {}
    for run, dead in enumerate((False, True)):
        console = Console(Settings(data_dir=tmp_path / f"data{run}"))
        stage.register(console.store)
        with console_client(console) as client:
            spec = stage.show_spec(loop=False, every=4) | {"profile": "paper"}
            spec["source"]["lossless"] = True
            if dead:
                spec["outputs"] = [{"protocol": "vmc", "host": "127.0.0.1", "port": free_port()}]
            show = client.post("/api/shows", json=spec).json()
            client.post(f"/api/shows/{show['id']}/start")
            while (rec := client.get(f"/api/shows/{show['id']}").json())["state"] != "stopped":
                time.sleep(0.1)
            frames[dead] = rec["frames"]
            rates[dead].append(rec["stats"]["fps"])
    assert frames[True] == frames[False] > 200
    print(f"frame rate without a target {rates[False]}, with a dead one {rates[True]}")
