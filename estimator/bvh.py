"""BVH motion files: read (any channel order, position channels on any joint, End Sites),
forward kinematics in metres, and write.

BVH semantics followed here (as in most readers): a joint's local transform is a translation
by its OFFSET, whose components are replaced by the joint's position channels when it has
them, followed by its rotation channels applied as intrinsic rotations in the listed order.
Angles in the file are degrees; lengths are converted to metres by `unit_m`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.skeleton import Skeleton, check_shape, forward_kinematics

log = logging.getLogger(__name__)

#: Known length units of BVH files, metres per file unit. "cmu": CMU's 1/0.45 inch.
UNITS_M: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}
_TYPICAL_SPAN_M = 1.8  # head-to-toe-ish span used to guess the unit of a human skeleton

_ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


@dataclass(frozen=True)
class BvhMotion:
    """A BVH recording.

    Attributes:
        names: joint names, parents first.
        parents: parent index per joint, -1 for the root.
        offsets: (J, 3) float64, OFFSET of each joint in file units.
        channels: per joint, its channel names in file order.
        end_sites: per joint, the End Site offset (3,) in file units or None.
        frame_time: seconds per frame.
        values: (F, C) float64 raw channel values (file units, degrees).
        unit_m: metres per file unit.
        source: where it came from (a path), for messages and provenance.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[np.ndarray | None, ...]
    frame_time: float
    values: np.ndarray
    unit_m: float = 1.0
    source: str = ""

    def __post_init__(self) -> None:
        J = len(self.names)
        check_shape("BvhMotion.offsets", self.offsets, (J, 3))
        if len(self.channels) != J or len(self.end_sites) != J or len(self.parents) != J:
            raise ValueError("BvhMotion: names, parents, channels and end_sites differ in length")
        n_ch = sum(len(c) for c in self.channels)
        check_shape("BvhMotion.values", self.values, (None, n_ch))
        if not (self.frame_time > 0 and math.isfinite(self.frame_time)):
            raise ValueError(f"BvhMotion.frame_time must be > 0 seconds, got {self.frame_time}")
        for c in (ch for chs in self.channels for ch in chs):
            if c not in _ROTATION_CHANNELS and c not in _POSITION_CHANNELS:
                raise ValueError(f"BvhMotion: unknown channel {c!r}")

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def _channel_columns(self) -> list[int]:
        starts = np.cumsum([0] + [len(c) for c in self.channels])
        return [int(s) for s in starts[:-1]]

    def skeleton(self) -> Skeleton:
        """The file's rest skeleton in metres (root offset = OFFSET of the root)."""
        return Skeleton(self.names, self.parents, self.offsets * self.unit_m)

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) float64 local rotation matrices from the rotation channels."""
        F, J = self.num_frames, len(self.names)
        out = np.broadcast_to(np.eye(3), (F, J, 3, 3)).copy()
        for j, (start, chans) in enumerate(zip(self._channel_columns(), self.channels, strict=True)):
            cols = [start + i for i, c in enumerate(chans) if c in _ROTATION_CHANNELS]
            if not cols:
                continue
            axes = "".join(_ROTATION_CHANNELS[chans[c - start]] for c in cols)
            # Upper-case axes = intrinsic rotations, applied in the listed order.
            out[:, j] = Rotation.from_euler(axes, self.values[:, cols], degrees=True).as_matrix()
        return out

    def local_offsets(self) -> np.ndarray:
        """(F, J, 3) float64 metres: each joint's offset, position channels replacing it."""
        F = self.num_frames
        out = np.broadcast_to(self.offsets, (F, *self.offsets.shape)).copy()
        for j, (start, chans) in enumerate(zip(self._channel_columns(), self.channels, strict=True)):
            for i, c in enumerate(chans):
                if c in _POSITION_CHANNELS:
                    out[:, j, _POSITION_CHANNELS[c]] = self.values[:, start + i]
        return out * self.unit_m

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Global rotations (F, J, 3, 3) and joint positions (F, J, 3) metres, file's world."""
        offs = self.local_offsets()
        return forward_kinematics(self.skeleton(), self.local_rotations(), offs[:, 0], local_offsets=offs)

    def end_site_positions(self, global_rotations: np.ndarray, positions: np.ndarray) -> dict[int, np.ndarray]:
        """World positions (F, 3) metres of each End Site, keyed by its joint's index."""
        out = {}
        for j, es in enumerate(self.end_sites):
            if es is not None:
                out[j] = positions[:, j] + global_rotations[:, j] @ (np.asarray(es) * self.unit_m)
        return out


def guess_unit(offsets: np.ndarray, parents: Sequence[int]) -> str:
    """Guess the length unit of a human skeleton from its bone lengths.

    Takes the two longest chains hanging from the first branching joint (about head to
    toe, or hand to toe) and picks the unit that makes their sum closest to 1.8 m.
    """
    J = len(parents)
    children: list[list[int]] = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    lengths = np.linalg.norm(offsets, axis=1)

    def longest(j: int) -> float:
        return float(lengths[j] + max((longest(c) for c in children[j]), default=0.0))

    branch = 0
    while len(children[branch]) == 1:
        branch = children[branch][0]
    chains = sorted((longest(c) for c in children[branch]), reverse=True)
    span = sum(chains[:2]) if chains else 0.0
    if span <= 0:
        return "m"
    return min(UNITS_M, key=lambda u: abs(math.log(span * UNITS_M[u] / _TYPICAL_SPAN_M)))


def _tokens(text: str) -> Iterator[tuple[str, int]]:
    for line_no, line in enumerate(text.splitlines(), start=1):
        for tok in line.split():
            yield tok, line_no


def read_bvh(path: str | Path, unit: str | float | None = None) -> BvhMotion:
    """Read a BVH file.

    Args:
        path: the file.
        unit: length unit of the file, a key of `UNITS_M`, metres per unit, or None to guess
            it from the skeleton's size.

    Returns:
        The motion, with `unit_m` set.

    Raises:
        BvhError: naming the file and line of what is wrong.
        FileNotFoundError: when the file is missing.
    """
    path = Path(path)
    text = path.read_text(errors="replace")
    toks = list(_tokens(text))
    pos = 0

    def fail(msg: str, line: int | None = None) -> BvhError:
        where = f"{path}:{line}" if line else str(path)
        return BvhError(f"{where}: {msg}")

    def take(expected: str | None = None) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            raise fail(f"unexpected end of file (expected {expected or 'more data'})")
        tok, line = toks[pos]
        pos += 1
        if expected is not None and tok.upper() != expected.upper():
            raise fail(f"expected {expected!r}, found {tok!r}", line)
        return tok, line

    def take_float() -> float:
        tok, line = take()
        try:
            return float(tok)
        except ValueError:
            raise fail(f"expected a number, found {tok!r}", line) from None

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[np.ndarray | None] = []

    take("HIERARCHY")
    stack: list[int] = []
    kw, line = take("ROOT")
    while True:
        if kw.upper() in ("ROOT", "JOINT"):
            name, line = take()
            take("{")
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            end_sites.append(None)
            stack.append(len(names) - 1)
        elif kw.upper() == "END":
            take("Site")
            take("{")
            take("OFFSET")
            es = np.array([take_float() for _ in range(3)])
            take("}")
            if not stack:
                raise fail("End Site outside a joint", line)
            end_sites[stack[-1]] = es
        elif kw.upper() == "OFFSET":
            if not stack:
                raise fail("OFFSET outside a joint", line)
            offsets[stack[-1]] = [take_float() for _ in range(3)]
        elif kw.upper() == "CHANNELS":
            n_tok, n_line = take()
            if not n_tok.isdigit():
                raise fail(f"CHANNELS needs a count, found {n_tok!r}", n_line)
            chans = tuple(take()[0] for _ in range(int(n_tok)))
            for c in chans:
                if c not in _ROTATION_CHANNELS and c not in _POSITION_CHANNELS:
                    raise fail(f"unknown channel {c!r} (expected X/Y/Z position or rotation)", line)
            channels[stack[-1]] = chans
        elif kw == "}":
            if not stack:
                raise fail("unbalanced '}'", line)
            stack.pop()
            if not stack:
                break
        else:
            raise fail(f"unexpected {kw!r} in HIERARCHY", line)
        kw, line = take()

    take("MOTION")
    take("Frames:")
    n_tok, n_line = take()
    try:
        n_frames = int(n_tok)
    except ValueError:
        raise fail(f"Frames: needs a whole number, found {n_tok!r}", n_line) from None
    take("Frame")
    take("Time:")
    frame_time = take_float()
    n_ch = sum(len(c) for c in channels)
    rest = toks[pos:]
    if len(rest) < n_frames * n_ch:
        have = len(rest) // n_ch if n_ch else 0
        raise fail(f"header says {n_frames} frames of {n_ch} channels but the file holds {have}")
    if len(rest) > n_frames * n_ch:
        log.warning("%s: %d values after the last frame ignored", path, len(rest) - n_frames * n_ch)
    try:
        values = np.array([float(t) for t, _ in rest[: n_frames * n_ch]], dtype=np.float64)
    except ValueError as exc:
        raise fail(f"non-numeric value in MOTION: {exc}") from None
    values = values.reshape(n_frames, n_ch)
    if frame_time <= 0:
        raise fail(f"Frame Time must be > 0 seconds, got {frame_time}")

    offs = np.array(offsets, dtype=np.float64)
    if unit is None:
        unit = guess_unit(offs, parents)
        log.info("%s: length unit guessed as %s", path, unit)
    if isinstance(unit, str):
        if unit not in UNITS_M:
            raise ValueError(f"unknown BVH unit {unit!r}; use one of {', '.join(UNITS_M)} or metres per unit")
        unit_m = UNITS_M[unit]
    else:
        unit_m = float(unit)
    return BvhMotion(
        names=tuple(names),
        parents=tuple(parents),
        offsets=offs,
        channels=tuple(channels),
        end_sites=tuple(end_sites),
        frame_time=frame_time,
        values=values,
        unit_m=unit_m,
        source=str(path),
    )


def motion_from_rotations(
    skeleton: Skeleton,
    local_rotations: np.ndarray,
    root_positions: np.ndarray,
    frame_time: float,
    end_sites: Sequence[np.ndarray | None] | None = None,
    rotation_order: str = "ZXY",
    source: str = "",
) -> BvhMotion:
    """A BvhMotion (metres) for a posture sequence of `skeleton`, ready for `write_bvh`.

    Args:
        skeleton: rig whose rest orientations are the identity.
        local_rotations: (F, J, 3, 3) float64.
        root_positions: (F, 3) float64 metres, world.
        frame_time: seconds per frame.
        end_sites: optional End Site offset per joint (metres).
        rotation_order: intrinsic Euler order written for every joint.
    """
    F, J = local_rotations.shape[:2]
    check_shape("local_rotations", local_rotations, (F, skeleton.num_joints, 3, 3))
    check_shape("root_positions", root_positions, (F, 3))
    eul = Rotation.from_matrix(local_rotations.reshape(-1, 3, 3)).as_euler(rotation_order, degrees=True)
    eul = eul.reshape(F, J, 3)
    rot_names = tuple(f"{a}rotation" for a in rotation_order)
    channels = [("Xposition", "Yposition", "Zposition", *rot_names)] + [rot_names] * (J - 1)
    values = np.concatenate([root_positions, eul.reshape(F, 3 * J)], axis=1)
    offsets = skeleton.rest_offsets.copy()
    offsets[0] = 0.0
    es = tuple(end_sites) if end_sites is not None else tuple([None] * J)
    return BvhMotion(skeleton.names, skeleton.parents, offsets, tuple(channels), es, frame_time, values, 1.0, source)


def write_bvh(motion: BvhMotion, path: str | Path, unit_m: float | None = None, precision: int = 6) -> None:
    """Write `motion` as BVH. Lengths are written in units of `unit_m` metres (default:
    the motion's own unit)."""
    scale = motion.unit_m / (unit_m or motion.unit_m)
    lines = ["HIERARCHY"]
    children: list[list[int]] = [[] for _ in motion.names]
    for j, p in enumerate(motion.parents):
        if p >= 0:
            children[p].append(j)

    def fmt(v: Sequence[float] | np.ndarray) -> str:
        return " ".join(f"{x:.{precision}f}" for x in v)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        kw = "ROOT" if motion.parents[j] < 0 else "JOINT"
        lines.append(f"{ind}{kw} {motion.names[j]}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {fmt(motion.offsets[j] * scale)}")
        if motion.channels[j]:
            lines.append(f"{ind}\tCHANNELS {len(motion.channels[j])} {' '.join(motion.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        es = motion.end_sites[j]
        if es is not None or not children[j]:
            es_v = np.zeros(3) if es is None else np.asarray(es)
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {fmt(es_v * scale)}", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {motion.num_frames}", f"Frame Time: {motion.frame_time:.8f}"]
    vals = motion.values.copy()
    col = 0
    for chans in motion.channels:
        for c in chans:
            if c in _POSITION_CHANNELS:
                vals[:, col] *= scale
            col += 1
    lines += [fmt(row) for row in vals]
    Path(path).write_text("\n".join(lines) + "\n")
