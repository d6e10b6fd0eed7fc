"""Camera sets in other tools' files: OpenCV's FileStorage (YAML or XML, read and written by
`cv2.FileStorage`) and the TOML of aniposelib and Pose2Sim (read with `tomllib`, written with
`tomli_w`). Conversions go through `estimator.camera.CameraSet`: metres, and poses from the
world to the camera (x_cam = R @ X_world + t).

OpenCV, one camera (the layout of OpenCV's calibration sample): `camera_matrix`,
`distortion_coefficients`, `image_width`, `image_height`, optionally `camera_name` and the
pose as `rvec` (Rodrigues) or `R` (3 x 3) with `tvec` or `T`. Several cameras (EasyMocap's
keys, as Pose2Sim converts them): `names`, then per camera `K_<name>`, `dist_<name>`,
`size_<name>` ([width, height]), `Rot_<name>` (3 x 3) or `R_<name>` (Rodrigues) and `T_<name>`.

TOML: a `[cam_N]` table per camera with `name`, `size` ([width, height]), `matrix`,
`distortions`, `rotation` (Rodrigues) and `translation`, and a `[metadata]` table.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from estimator.camera import Camera, CameraSet, CameraSetError

Format = Literal["opencv", "toml"]
Unit = Literal["m", "mm"]
Convention = Literal["world-to-camera", "camera-to-world"]
FORMATS: tuple[Format, ...] = ("opencv", "toml")
UNIT_M = {"m": 1.0, "mm": 0.001}
#: Camera names usable in OpenCV FileStorage keys (`K_<name>`).
KEY_SAFE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: A translation longer than this many metres is taken for millimetres written as metres.
MAX_STAGE_M = 100.0


class CameraFileError(ValueError):
    """A camera file that cannot be read as asked; the message names the file and what is
    wrong (a key, a matrix, a convention), and how to fix it."""


def format_of(path: Path) -> Format:
    suffix = path.suffix.lower()
    if suffix in (".yml", ".yaml", ".xml"):
        return "opencv"
    if suffix == ".toml":
        return "toml"
    raise CameraFileError(f"{path}: cannot tell the format from {suffix!r}; give --format opencv or toml")


def matrix(path: Path, what: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a float64 array of `shape`, or a CameraFileError naming it."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CameraFileError(f"{path}: {what} is not numbers") from None
    if a.size != int(np.prod(shape)) or (a.ndim == len(shape) and a.shape != shape):
        raise CameraFileError(f"{path}: {what} is {'x'.join(map(str, a.shape))}, expected {'x'.join(map(str, shape))}")
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise CameraFileError(f"{path}: {what} holds a number that is not finite")
    return a


def rotation(path: Path, what: str, value: Any) -> np.ndarray:
    """A rotation from a Rodrigues vector (3) or a matrix (3 x 3), checked."""
    a = np.asarray(value, dtype=np.float64)
    R = cv2.Rodrigues(matrix(path, what, a, (3,)))[0] if a.size == 3 else matrix(path, what, a, (3, 3))
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise CameraFileError(f"{path}: {what} is not a rotation (orthonormal with determinant +1)")
    return R


def camera(
    path: Path,
    name: str,
    size: Any,
    K: Any,
    dist: Any,
    R: np.ndarray,
    t: Any,
    unit: Unit,
    fps: float,
) -> Camera:
    """One camera from a file's values, as written (pose not yet converted)."""
    Km = matrix(path, f"camera {name}: the camera matrix", K, (3, 3))
    if Km[0, 0] <= 0 or Km[1, 1] <= 0:
        raise CameraFileError(f"{path}: camera {name}: the focal lengths must be positive, got {Km[0, 0]}, {Km[1, 1]}")
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise CameraFileError(
            f"{path}: camera {name}: {d.size} distortion coefficients (OpenCV takes 4, 5, 8, 12 or 14)"
        )
    wh = matrix(path, f"camera {name}: the image size", size, (2,))
    if np.any(wh <= 0) or np.any(wh != np.round(wh)):
        raise CameraFileError(f"{path}: camera {name}: the image size must be two positive integers, got {wh.tolist()}")
    tv = matrix(path, f"camera {name}: the translation", t, (3,)) * UNIT_M[unit]
    return Camera(name, (int(wh[0]), int(wh[1])), fps, Km, d, R, tv)


def flip(c: Camera) -> Camera:
    """The camera with its pose read the other way (world-to-camera <-> camera-to-world)."""
    return Camera(c.name, c.size_wh, c.fps, c.K, c.dist, c.R.T, -c.R.T @ c.t)


def cameras_facing(cams: list[Camera]) -> int:
    """How many cameras have in front of them the point their optical axes pass closest to
    (a rig looks at one stage; poses read in the wrong convention point anywhere). All of
    them for a single camera or parallel axes, where nothing can be told."""
    if len(cams) < 2:
        return len(cams)
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in cams:
        d = c.R[2]  # the optical axis in the world
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.center_world
    if np.linalg.cond(A) > 1e8:
        return len(cams)
    p = np.linalg.solve(A, b)
    return sum(float(c.R[2] @ (p - c.center_world)) > 0 for c in cams)


def finish(path: Path, cams: list[Camera], unit: Unit, convention: Convention) -> CameraSet:
    """The cameras with their poses world-to-camera and in metres; a CameraFileError when
    the file's numbers say it was written in another convention than the one given."""
    if not cams:
        raise CameraFileError(f"{path}: no cameras found")
    if convention == "camera-to-world":  # the file gives the camera's pose in the world
        cams = [flip(c) for c in cams]
    longest = max(float(np.linalg.norm(c.t)) for c in cams)
    if unit == "m" and longest > MAX_STAGE_M:
        raise CameraFileError(
            f"{path}: translations up to {longest:.0f} m: this looks like millimetres (Qualisys, Vicon, aniposelib "
            "with a board in mm); give the unit mm (--unit mm)"
        )
    seen, seen_flipped = cameras_facing(cams), cameras_facing([flip(c) for c in cams])
    if seen < len(cams) and seen_flipped > seen:
        other = "camera-to-world" if convention == "world-to-camera" else "world-to-camera"
        raise CameraFileError(
            f"{path}: read as {convention} poses, {len(cams) - seen} of {len(cams)} cameras look away from where "
            f"the others look, and as {other} poses {len(cams) - seen_flipped}: this looks like {other} poses; "
            f"give the convention {other} (--convention {other})"
        )
    try:
        return CameraSet.from_dict(CameraSet(tuple(cams), ()).to_dict(), where=str(path))
    except CameraSetError as exc:
        raise CameraFileError(str(exc)) from None


def read_opencv(path: Path, unit: Unit, convention: Convention, fps: float) -> CameraSet:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise CameraFileError(f"{path}: OpenCV cannot read it as FileStorage YAML or XML")
    try:

        def node(key: str, required: bool = True) -> Any:
            n = fs.getNode(key)
            if n.empty():
                if required:
                    raise CameraFileError(f"{path}: no {key!r}")
                return None
            if n.isSeq():
                return [n.at(i).real() if n.at(i).isReal() else n.at(i).string() for i in range(n.size())]
            if n.isString():
                return n.string()
            if n.isReal() or n.isInt():
                return n.real()
            return n.mat()

        cams = []
        names = node("names", required=False)
        if names is None:  # one camera, OpenCV's calibration sample layout
            name = node("camera_name", required=False) or path.stem
            pose = (node("rvec", False), node("R", False), node("tvec", False), node("T", False))
            rot = pose[0] if pose[0] is not None else pose[1]
            trans = pose[2] if pose[2] is not None else pose[3]
            R = rotation(path, "the rotation", rot) if rot is not None else np.eye(3)
            size = [node("image_width"), node("image_height")]
            cam = camera(
                path,
                str(name),
                size,
                node("camera_matrix"),
                node("distortion_coefficients"),
                R,
                np.zeros(3) if trans is None else trans,
                unit,
                fps,
            )
            if trans is None:  # a lens without a pose: in front of the origin, for a set of one
                cam = Camera(cam.name, cam.size_wh, fps, cam.K, cam.dist, np.eye(3), np.array([0.0, 0.0, 1.0]))
            cams.append(cam)
        else:
            for name in names:
                rot = node(f"Rot_{name}", False)
                R = (
                    rotation(path, f"Rot_{name}", rot)
                    if rot is not None
                    else rotation(path, f"R_{name}", node(f"R_{name}"))
                )
                cam = camera(
                    path,
                    str(name),
                    node(f"size_{name}"),
                    node(f"K_{name}"),
                    node(f"dist_{name}"),
                    R,
                    node(f"T_{name}"),
                    unit,
                    fps,
                )
                cams.append(cam)
    finally:
        fs.release()
    return finish(path, cams, unit, convention)


def read_toml(path: Path, unit: Unit, convention: Convention, fps: float) -> CameraSet:
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CameraFileError(f"{path}: not TOML: {exc}") from None
    cams = []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        name = str(table.get("name", key))
        missing = [k for k in ("size", "matrix", "distortions", "rotation", "translation") if k not in table]
        if missing:
            raise CameraFileError(f"{path}: [{key}] has no {', '.join(missing)}")
        if table.get("fisheye"):
            raise CameraFileError(f"{path}: [{key}] is a fisheye camera; only the pinhole model is supported")
        R = rotation(path, f"[{key}] rotation", table["rotation"])
        cam = camera(
            path, name, table["size"], table["matrix"], table["distortions"], R, table["translation"], unit, fps
        )
        cams.append(cam)
    return finish(path, cams, unit, convention)


def import_cameras(
    path: Path,
    fmt: Format | None = None,
    unit: Unit = "m",
    convention: Convention = "world-to-camera",
    fps: float = 100.0,
) -> CameraSet:
    """A camera set from another tool's file (CameraFileError says why not)."""
    if not path.is_file():
        raise CameraFileError(f"{path} does not exist")
    reader: Callable[[Path, Unit, Convention, float], CameraSet] = {"opencv": read_opencv, "toml": read_toml}[
        fmt or format_of(path)
    ]
    return reader(path, unit, convention, fps)


def export_cameras(cams: CameraSet, path: Path, fmt: Format | None = None) -> None:
    """`cams` as another tool's file: metres, world-to-camera poses."""
    fmt = fmt or format_of(path)
    bad = [c.name for c in cams.cameras if not KEY_SAFE.match(c.name)]
    if fmt == "opencv" and bad:
        raise CameraFileError(
            f"cameras {bad}: OpenCV's keys take letters, digits and '_' only; rename them or export as toml"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "toml":
        import tomli_w

        data: dict[str, Any] = {}
        for i, c in enumerate(cams.cameras):
            data[f"cam_{i}"] = {
                "name": c.name,
                "size": [int(c.size_wh[0]), int(c.size_wh[1])],
                "matrix": c.K.tolist(),
                "distortions": c.dist.ravel().tolist(),
                "rotation": cv2.Rodrigues(c.R)[0].ravel().tolist(),
                "translation": c.t.ravel().tolist(),
                "fisheye": False,
            }
        data["metadata"] = {"adjusted": False, "error": 0.0}
        path.write_text(tomli_w.dumps(data))
        return
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for c in cams.cameras:
            fs.write("", c.name)
        fs.endWriteStruct()
        for c in cams.cameras:
            fs.write(f"K_{c.name}", c.K)
            fs.write(f"dist_{c.name}", c.dist.reshape(1, -1))
            fs.write(f"size_{c.name}", np.array([[c.size_wh[0], c.size_wh[1]]], dtype=np.float64))
            fs.write(f"Rot_{c.name}", c.R)
            fs.write(f"R_{c.name}", cv2.Rodrigues(c.R)[0])
            fs.write(f"T_{c.name}", c.t.reshape(3, 1))
    finally:
        fs.release()
