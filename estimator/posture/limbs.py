"""Postures beyond the dictionary's (beyond the paper; off by default).

The dictionary holds whole postures, and on most failure frames the joint furthest off is
a hand (docs/estimation.md): the right arm may be in one prototype and the right torso
and legs in another, or in none. Two steps after the search change the winner's arms:

* **arm recombination** (`search.arm_donors`): each arm in turn is replaced by the same
  arm (its local rotations from the shoulder down, so it hangs from the winner's own
  torso) of each of the best-scoring other candidates of the local search, and the
  variant that scores best is kept;
* **the dictionary's arms** (`beyond.arm_spread`): the local candidates hold the arms of
  postures near the winner's, so an arm that moves on its own (a wave begun while she
  still walks) is in none of them. Each arm is therefore also tried with a few arms spread
  over every arm the dictionary holds (`spread_limbs`), then with those nearest the best
  (`nearest_limbs`): a coarse-to-fine search in the space of the arm alone;
* **refinement** (`search.refine_steps_deg`): each of a few joints is turned about its
  local axes by a shrinking step, keeping the turns that raise the score.

Either decides an arm with the rest of the body held fixed, so the score compares only
what the arm changes.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from estimator.skeleton import (
    Skeleton,
    check_shape,
    forward_kinematics,
    matrix_from_quat_wxyz,
    quat_wxyz_from_matrix,
)

#: The joints whose subtrees are the arms, in the order they are recombined.
ARM_ROOTS: tuple[str, ...] = ("LeftShoulder", "RightShoulder")


def limb_chains(skeleton: Skeleton, roots: tuple[str, ...] = ARM_ROOTS) -> list[np.ndarray]:
    """Per root joint: the indices of it and every joint below it (its limb)."""
    chains = []
    for name in roots:
        j = skeleton.index(name)
        chains.append(np.array([j, *skeleton.descendants(j)], dtype=np.int64))
    return chains


def limb_shapes(skeleton: Skeleton, rotations: np.ndarray, chain: np.ndarray) -> np.ndarray:
    """(B, 3 n) metres: where the n joints of `chain` lie for each of the B postures'
    local rotations (B, J, 4) wxyz, relative to the limb's root's parent and in its frame:
    the limb's shape alone, whatever the torso does. Comparable across postures because
    with_limb carries a limb over by exactly these local rotations."""
    check_shape("rotations", rotations, (None, skeleton.num_joints, 4))
    B, J = rotations.shape[0], skeleton.num_joints
    R = np.broadcast_to(np.eye(3), (B, J, 3, 3)).copy()
    R[:, chain] = matrix_from_quat_wxyz(rotations[:, chain])
    _, pos = forward_kinematics(skeleton, R, np.zeros((B, 3)))
    parent = skeleton.parents[int(chain[0])]
    return (pos[:, chain] - pos[:, parent : parent + 1]).reshape(B, -1)


def spread_limbs(shapes: np.ndarray, count: int) -> np.ndarray:
    """(<= count,) rows of `shapes` (B, D) spread over all of them: farthest-point
    sampling, the first the row nearest their mean, each next the row furthest from those
    taken (Euclidean). Deterministic."""
    check_shape("shapes", shapes, (None, None))
    if count <= 0 or shapes.shape[0] == 0:
        return np.zeros(0, np.int64)
    taken = [int(np.argmin(np.linalg.norm(shapes - shapes.mean(axis=0), axis=1)))]
    nearest = np.linalg.norm(shapes - shapes[taken[0]], axis=1)
    while len(taken) < min(count, shapes.shape[0]):
        far = int(np.argmax(nearest))
        if nearest[far] <= 0:
            break  # every shape left equals one taken
        taken.append(far)
        nearest = np.minimum(nearest, np.linalg.norm(shapes - shapes[far], axis=1))
    return np.array(taken, np.int64)


def nearest_limbs(shapes: np.ndarray, target: np.ndarray, count: int, spacing_m: float) -> np.ndarray:
    """(<= count,) rows of `shapes` (B, D) near `target` (D,), nearest first, each more
    than `spacing_m` from the target and from every row taken before it: neighbouring
    prototypes are a recording's consecutive frames and often hold the same limb."""
    check_shape("shapes", shapes, (None, None))
    check_shape("target", target, (shapes.shape[1],))
    shapes = np.ascontiguousarray(shapes, dtype=np.float64)
    dist = np.linalg.norm(shapes - target, axis=1)
    order = np.argsort(dist, kind="stable")
    order = order[dist[order] > spacing_m]
    return _spaced(shapes, order, count, spacing_m)


@njit(cache=True, nogil=True)
def _spaced(shapes: np.ndarray, order: np.ndarray, count: int, spacing_m: float) -> np.ndarray:
    """The first `count` rows of `order` each more than `spacing_m` from every row taken
    before it. Compiled: in a large dictionary most rows near the target lie within the
    spacing of one taken, and a numpy call per row tried cost more than the views the arms
    are scored with."""
    taken = np.empty(min(count, order.size), np.int64)
    n = 0
    limit = spacing_m * spacing_m
    D = shapes.shape[1]
    for row in order:
        if n == taken.size:
            break
        far = True
        for i in range(n):
            d = 0.0
            for k in range(D):
                e = shapes[taken[i], k] - shapes[row, k]
                d += e * e
            if d <= limit:
                far = False
                break
        if far:
            taken[n] = row
            n += 1
    return taken[:n]


def with_limb(base: np.ndarray, donors: np.ndarray, chain: np.ndarray) -> np.ndarray:
    """(K, J, 4) local rotations (quaternions wxyz): `base` (J, 4) with the joints of
    `chain` taken from each of the `donors` (K, J, 4)."""
    check_shape("base", base, (None, 4))
    check_shape("donors", donors, (None, base.shape[0], 4))
    out = np.repeat(base[None], donors.shape[0], axis=0)
    out[:, chain] = donors[:, chain]
    return out


def turned_joints(rotations: np.ndarray, joints: np.ndarray, angle_rad: float) -> np.ndarray:
    """(6 n, J, 4) wxyz: `rotations` (J, 4) with one of the n `joints` turned by
    +-`angle_rad` about one of its local axes x, y, z (rows: joint-major, then axis, then
    sign), for a local search beyond the dictionary's postures."""
    check_shape("rotations", rotations, (None, 4))
    steps = np.concatenate([np.eye(3) * angle_rad, -np.eye(3) * angle_rad])[[0, 3, 1, 4, 2, 5]]  # +x -x +y ...
    turn = Rotation.from_rotvec(steps).as_matrix()  # (6, 3, 3), applied in the joint's own frame
    out = np.repeat(rotations[None], 6 * len(joints), axis=0)
    for i, j in enumerate(joints):
        out[6 * i : 6 * i + 6, j] = quat_wxyz_from_matrix(matrix_from_quat_wxyz(rotations[j]) @ turn)
    return out


def best_turns(rotations: np.ndarray, turned: np.ndarray, gains: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(J, 4): `rotations` with each joint's best turn of `turned` (`turned_joints`' rows)
    applied where it gained (gains (6 n,) > 0), all at once: the joints of different
    limbs hardly affect each other's silhouette, so their gains add."""
    out = rotations.copy()
    for i, j in enumerate(joints):
        k = 6 * i + int(np.argmax(gains[6 * i : 6 * i + 6]))
        if gains[k] > 0:
            out[j] = turned[k, j]
    return out


def distinct_limbs(current: np.ndarray, donors: np.ndarray, chain: np.ndarray, min_angle_rad: float) -> np.ndarray:
    """Positions (<= K,) of the `donors` (K, J, 4) whose limb `chain` differs from the limb
    of `current` (J, 4) and from every donor kept before it by more than `min_angle_rad`: the
    largest angle between the two rotations of a joint of the chain. Order kept."""
    check_shape("current", current, (None, 4))
    check_shape("donors", donors, (None, current.shape[0], 4))
    limbs = np.concatenate([current[None, chain], donors[:, chain]])  # (1 + K, n, 4)
    kept = [0]
    cos_half = np.cos(min_angle_rad / 2.0)
    for k in range(1, len(limbs)):
        # |q1 . q2| = cos(angle / 2) per joint; the limb differs where some joint's angle is larger.
        dots = np.abs(np.einsum("anq,nq->an", limbs[kept], limbs[k]))
        if (dots.min(axis=1) < cos_half).all():
            kept.append(k)
    return np.array(kept[1:], dtype=np.int64) - 1
