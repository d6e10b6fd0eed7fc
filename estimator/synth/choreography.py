"""A procedural runway choreography that needs no recorded files.

The performer walks along the runway, stops and holds poses at given places, turns, and
walks back (the paper's Fig. 5b scenarios). Postures are built from a parametric walk cycle
and a small library of held poses, blended by slerp. Local rotations follow the rig's
convention (world-aligned rest frames): hip flexion moves a leg forward with a rotation
about -X, knee flexion about +X, and so on; the rest posture is MakeHuman's A-pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.retarget import Motion
from estimator.skeleton import Skeleton

Euler = tuple[tuple[str, float], ...]  # ((axis, degrees), ...) applied left to right, intrinsic


def _rot(spec: Euler) -> np.ndarray:
    R = np.eye(3)
    for axis, deg in spec:
        R = R @ Rotation.from_euler(axis, deg, degrees=True).as_matrix()
    return R


#: Arms hanging at the sides instead of MakeHuman's A-pose.
_ARMS_DOWN: dict[str, Euler] = {"LeftArm": (("z", -36.0),), "RightArm": (("z", 36.0),)}

#: Held poses, as rotations added on top of the standing posture.
POSES: dict[str, dict[str, Euler]] = {
    "stand": {},
    "hand_on_hip": {
        "LeftArm": (("z", 30.0), ("x", 15.0)),
        "LeftForeArm": (("y", -20.0), ("z", -75.0)),
        "Hips": (("z", 3.0),),
        "RightUpLeg": (("x", -8.0),),
        "RightLeg": (("x", 12.0),),
    },
    "hands_on_hips": {
        "LeftArm": (("z", 30.0), ("x", 15.0)),
        "LeftForeArm": (("y", -20.0), ("z", -75.0)),
        "RightArm": (("z", -30.0), ("x", 15.0)),
        "RightForeArm": (("y", 20.0), ("z", 75.0)),
    },
    "weight_shift": {
        "Hips": (("z", -5.0), ("y", 12.0)),
        "LeftUpLeg": (("z", 5.0), ("x", -12.0)),
        "LeftLeg": (("x", 20.0),),
        "RightUpLeg": (("z", 4.0),),
        "Spine": (("z", 4.0),),
        "Head": (("y", -15.0),),
    },
    "arm_raised": {
        "RightArm": (("z", 20.0), ("x", -110.0)),
        "RightForeArm": (("x", -20.0),),
        "LeftArm": (("x", -10.0),),
        "Head": (("x", -10.0),),
    },
    "look_side": {
        "Spine": (("y", 15.0),),
        "Neck": (("y", 20.0),),
        "Head": (("y", 20.0),),
        "LeftArm": (("x", 20.0),),
        "RightArm": (("x", -20.0),),
    },
    "bow": {
        "LowerBack": (("x", 15.0),),
        "Spine": (("x", 15.0),),
        "Spine1": (("x", 10.0),),
        "Head": (("x", 10.0),),
        "LeftArm": (("x", -15.0),),
        "RightArm": (("x", -15.0),),
    },
}


@dataclass(frozen=True)
class Step:
    """One step of a choreography: exactly one of walk_to, pose, turn_deg, wait_s is set."""

    walk_to: tuple[float, float] | None = None
    pose: str | None = None
    hold_s: float = 1.5
    turn_deg: float | None = None
    wait_s: float | None = None

    def __post_init__(self) -> None:
        set_ = [x is not None for x in (self.walk_to, self.pose, self.turn_deg, self.wait_s)]
        if sum(set_) != 1:
            raise ValueError(f"a choreography step needs exactly one of walk_to, pose, turn_deg, wait_s: {self}")
        if self.pose is not None and self.pose not in POSES:
            raise ValueError(f"unknown pose {self.pose!r}; known poses: {', '.join(POSES)}")
        if self.hold_s <= 0:
            raise ValueError(f"hold_s must be > 0, got {self.hold_s}")


@dataclass(frozen=True)
class Gait:
    """Walk-cycle parameters; vary them to make distinct performers or recordings."""

    speed_mps: float = 1.1
    stride_s: float = 1.05
    hip_swing_deg: float = 22.0
    knee_swing_deg: float = 45.0
    arm_swing_deg: float = 16.0
    elbow_deg: float = 12.0
    pelvis_yaw_deg: float = 5.0
    bob_m: float = 0.02
    arms_out_deg: float = 0.0


@dataclass(frozen=True)
class Choreography:
    """Steps, gait and how each held pose is performed.

    pose_gain scales every pose's angles; pose_jitter_deg adds a random offset (seeded by
    pose_seed) to each angle of each pose: another performance of the same choreography.
    """

    start: tuple[float, float] = (1.5, 0.5)
    start_heading_deg: float = 0.0
    steps: tuple[Step, ...] = ()
    gait: Gait = field(default_factory=Gait)
    blend_s: float = 0.4
    pose_gain: float = 1.0
    pose_jitter_deg: float = 0.0
    pose_seed: int = 0


def varied_pose(name: str, gain: float, jitter_deg: float, rng: np.random.Generator) -> dict[str, Euler]:
    """A held pose with its angles scaled by `gain` and jittered by N(0, jitter_deg)."""
    return {
        joint: tuple(
            (axis, gain * deg + float(rng.normal(0.0, jitter_deg)) if jitter_deg else gain * deg) for axis, deg in spec
        )
        for joint, spec in POSES[name].items()
    }


def _pose_rotations(skel: Skeleton, base: Mapping[str, Euler], extra: Mapping[str, Euler]) -> np.ndarray:
    R = np.broadcast_to(np.eye(3), (skel.num_joints, 3, 3)).copy()
    for name, spec in base.items():
        R[skel.index(name)] = _rot(spec) @ R[skel.index(name)]
    for name, spec in extra.items():
        R[skel.index(name)] = _rot(spec) @ R[skel.index(name)]
    return R


def _walk_rotations(skel: Skeleton, phase: np.ndarray, amp: np.ndarray, gait: Gait) -> np.ndarray:
    """(T, J, 3, 3) walk-cycle postures for gait phases (radians) scaled by amp in [0, 1]."""
    T = phase.size
    R = np.broadcast_to(np.eye(3), (T, skel.num_joints, 3, 3)).copy()

    def set_(name: str, axis: str, deg: np.ndarray, pre: Euler = ()) -> None:
        rot = Rotation.from_euler(axis, np.asarray(deg, dtype=np.float64)[:, None], degrees=True).as_matrix()
        R[:, skel.index(name)] = _rot(pre) @ rot if pre else rot

    s, c = np.sin(phase), np.cos(phase)
    # Legs: hip flexion (forward = -X), knee flexion during swing, ankle follow-through.
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        ss, cc = sign * s, sign * c
        set_(f"{side}UpLeg", "x", -amp * (gait.hip_swing_deg * ss + 4.0))
        knee = 4.0 + gait.knee_swing_deg * np.clip(cc, 0, None) ** 1.5
        set_(f"{side}Leg", "x", amp * knee + (1 - amp) * 3.0)
        set_(f"{side}Foot", "x", -amp * 10.0 * np.clip(-cc, 0, None))
        arm_z = -sign * (36.0 - gait.arms_out_deg)
        set_(f"{side}Arm", "x", amp * gait.arm_swing_deg * ss, pre=(("z", arm_z),))
        set_(f"{side}ForeArm", "x", -(gait.elbow_deg + amp * 6.0 * np.clip(ss, 0, None)))
    set_("Hips", "y", amp * gait.pelvis_yaw_deg * s)
    set_("Spine1", "y", -amp * gait.pelvis_yaw_deg * 1.2 * s)
    return R


def generate(choreo: Choreography, skeleton: Skeleton, hb: float, fps: float) -> Motion:
    """Posture sequence of a choreography.

    Args:
        choreo: the steps and gait.
        skeleton: the body's rig.
        hb: metres, standing hip height of the body.
        fps: frames per second of the result.

    Returns:
        Motion with root positions on the stage (metres, world).
    """
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    gait = choreo.gait
    dt = 1.0 / fps
    x, z = choreo.start
    heading = math.radians(choreo.start_heading_deg)
    phase = 0.0
    rows: list[tuple[float, float, float, float, float, str, float]] = []  # x z heading phase amp pose w

    def emit(n: int, amp_fn, pose: str, w_fn, move=None, turn=None) -> None:
        nonlocal x, z, heading, phase
        for i in range(n):
            a = float(amp_fn(i, n))
            if move is not None:
                x += move[0] * a * dt
                z += move[1] * a * dt
            if turn is not None:
                heading += turn / n
            phase += 2 * math.pi * dt / gait.stride_s * (a > 0.01)
            rows.append((x, z, heading, phase, a, pose, float(w_fn(i, n))))

    ramp_n = max(1, round(0.35 * fps))
    last_pose = "stand"
    for step in choreo.steps:
        if step.walk_to is not None:
            tx, tz = step.walk_to
            dist = math.hypot(tx - x, tz - z)
            if dist < 1e-6:
                continue
            target_heading = math.atan2(tx - x, tz - z)  # heading 0 faces +Z
            dh = (target_heading - heading + math.pi) % (2 * math.pi) - math.pi
            if abs(dh) > math.radians(10):
                emit(
                    max(1, round(abs(dh) / math.radians(180) * 1.2 * fps)),
                    lambda i, n: 0.5,
                    "stand",
                    lambda i, n: 0.0,
                    turn=dh,
                )
            heading = target_heading
            direction = ((tx - x) / dist, (tz - z) / dist)
            # Ramp up and down; the cruise length makes the distance come out right.
            ramp_dist = gait.speed_mps * ramp_n * dt  # two half-speed ramps
            cruise_n = max(0, round((dist - ramp_dist) / (gait.speed_mps * dt)))
            v = gait.speed_mps
            move = (direction[0] * v, direction[1] * v)
            w0 = 1.0 if last_pose != "stand" else 0.0
            emit(
                ramp_n,
                lambda i, n: (i + 1) / n,
                last_pose,
                lambda i, n, w0=w0: w0 * (1 - (i + 1) / n),
                move=move,
            )
            emit(cruise_n, lambda i, n: 1.0, "stand", lambda i, n: 0.0, move=move)
            emit(ramp_n, lambda i, n: 1 - (i + 1) / n, "stand", lambda i, n: 0.0, move=move)
            x, z = tx, tz
            last_pose = "stand"
        elif step.pose is not None:
            blend_n = max(1, round(choreo.blend_s * fps))
            hold_n = max(1, round(step.hold_s * fps))
            emit(blend_n, lambda i, n: 0.0, step.pose, lambda i, n: 0.5 - 0.5 * math.cos(math.pi * (i + 1) / n))
            emit(hold_n, lambda i, n: 0.0, step.pose, lambda i, n: 1.0)
            last_pose = step.pose
        elif step.turn_deg is not None:
            n = max(1, round(abs(step.turn_deg) / 180.0 * 1.2 * fps))
            w0 = 1.0 if last_pose != "stand" else 0.0
            emit(
                n,
                lambda i, n: 0.5,
                last_pose,
                lambda i, n, w0=w0: w0 * max(0.0, 1 - 3 * (i + 1) / n),
                turn=math.radians(step.turn_deg),
            )
            last_pose = "stand"
        elif step.wait_s is not None:
            emit(
                max(1, round(step.wait_s * fps)),
                lambda i, n: 0.0,
                last_pose,
                lambda i, n, held=last_pose != "stand": float(held),
            )
    if not rows:
        emit(1, lambda i, n: 0.0, "stand", lambda i, n: 0.0)

    arr = np.array([r[:5] for r in rows])
    poses = [r[5] for r in rows]
    weights = np.array([r[6] for r in rows])
    walk = _walk_rotations(skeleton, arr[:, 3], arr[:, 4], gait)
    out = walk.copy()
    stand = _pose_rotations(skeleton, _ARMS_DOWN, {})
    rng = np.random.default_rng(choreo.pose_seed)
    for name in sorted(set(poses)):
        sel = np.array([p == name for p in poses]) & (weights > 0)
        if not sel.any():
            continue
        target = _pose_rotations(skeleton, _ARMS_DOWN, varied_pose(name, choreo.pose_gain, choreo.pose_jitter_deg, rng))
        # Held poses are defined on top of standing; blend from the walk posture.
        for j in range(skeleton.num_joints):
            if np.allclose(target[j], stand[j]) and name != "stand":
                continue
            src = Rotation.from_matrix(walk[sel, j])
            dst = Rotation.from_matrix(np.broadcast_to(target[j], (int(sel.sum()), 3, 3)))
            delta = (src.inv() * dst).as_rotvec() * weights[sel, None]
            out[sel, j] = (src * Rotation.from_rotvec(delta)).as_matrix()
    # Heading about +Y applied to the root.
    yaw = Rotation.from_euler("y", arr[:, 2:3]).as_matrix()
    out[:, 0] = yaw @ out[:, 0]
    bob = gait.bob_m * arr[:, 4] * (np.abs(np.cos(arr[:, 3])) - 0.5)
    root = np.stack([arr[:, 0], hb - 0.01 + bob, arr[:, 1]], axis=1)
    return Motion(out, root, dt, source="procedural")


def default_runway(
    stage_length_m: float = 10.0,
    lane_x_m: float = 1.5,
    poses: Sequence[str] = ("hand_on_hip", "weight_shift"),
) -> Choreography:
    """Walk the runway, pose twice at different places, turn, walk back (paper Fig. 5b)."""
    L = stage_length_m
    return Choreography(
        start=(lane_x_m, 0.4),
        steps=(
            Step(walk_to=(lane_x_m, L / 3)),
            Step(pose=poses[0], hold_s=1.5),
            Step(walk_to=(lane_x_m, 2 * L / 3)),
            Step(pose=poses[1], hold_s=1.5),
            Step(walk_to=(lane_x_m, L - 0.6)),
            Step(turn_deg=180.0),
            Step(walk_to=(lane_x_m, 0.6)),
        ),
    )
