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

Qualisys QTM's calibration export (`.qca`, often saved as `.qca.txt`; read only), XML parsed
with defusedxml: per `<camera>`, `<fov_video>` (inclusive pixel bounds on the sensor),
`<transform>` (x, y, z: the camera's centre in the world, mm; r11..r33: its orientation) and
`<intrinsic>` (focalLengthU/V, centerPointU/V and the distortion coefficients in QTM's
sub-pixel units, 1/64 pixel). The conversion follows Pose2Sim's `calib_qca_fun`, the
converter QTM users rely on: the matrix M with M[i][j] = r(i+1)(j+1) rotates the world into
QTM's camera frame (y up, z backwards), so OpenCV's R = diag(1, -1, -1) @ M; all five
distortion coefficients are divided by 64 as Pose2Sim does; a `video_resolution` below the
1080p the sensor is calibrated at scales the pixels down.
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

Format = Literal["opencv", "toml", "qca"]
Unit = Literal["m", "mm"]
Convention = Literal["world-to-camera", "camera-to-world"]
FORMATS: tuple[Format, ...] = ("opencv", "toml", "qca")
#: The formats `export_cameras` writes (a .qca is QTM's own and only read here).
EXPORT_FORMATS: tuple[Format, ...] = ("opencv", "toml")
UNIT_M = {"m": 1.0, "mm": 0.001}
#: Camera names usable in OpenCV FileStorage keys (`K_<name>`).
KEY_SAFE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: A translation longer than this many metres is taken for millimetres written as metres.
MAX_STAGE_M = 100.0


class CameraFileError(ValueError):
    """A camera file that cannot be read as asked; the message names the file and what is
    wrong (a key, a matrix, a convention), and how to fix it."""


#: QTM's sub-pixel unit: focal lengths, principal points and sensor bounds are in 1/64 pixel.
QCA_SUBPIXELS = 64.0
#: The video height QTM's intrinsics refer to; `video_resolution` "540p" halves the pixels.
QCA_SENSOR_LINES = 1080.0
#: OpenCV's camera frame (y down, z forward) from QTM's (y up, z backwards).
CV_FROM_QTM = np.diag([1.0, -1.0, -1.0])
#: A principal point further from the image centre than this share of the image's width or
#: height is taken for a unit mistake (lenses put it near the middle).
CENTRAL_SHARE = 0.4
#: Camera centres all closer than this to the origin: a .qca in metres, where QTM writes mm.
MIN_RIG_MM = 50.0


def format_of(path: Path) -> Format:
    name = path.name.lower()
    if name.endswith((".qca", ".qca.txt")):
        return "qca"
    suffix = path.suffix.lower()
    if suffix in (".yml", ".yaml", ".xml"):
        return "opencv"
    if suffix == ".toml":
        return "toml"
    raise CameraFileError(
        f"{path}: cannot tell the format from {suffix!r}; give --format opencv, toml or qca "
        "(.yml/.yaml/.xml, .toml, .qca/.qca.txt)"
    )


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


def camera_set(path: Path, cams: list[Camera]) -> CameraSet:
    """The cameras as a checked camera set (no areas)."""
    try:
        return CameraSet.from_dict(CameraSet(tuple(cams), ()).to_dict(), where=str(path))
    except CameraSetError as exc:
        raise CameraFileError(str(exc)) from None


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
    return camera_set(path, cams)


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


def qca_number(path: Path, where: str, element: Any, attribute: str, default: float | None = None) -> float:
    """A number attribute of a .qca element, or a CameraFileError naming it."""
    raw = element.get(attribute)
    if raw is None:
        if default is not None:
            return default
        raise CameraFileError(f"{path}: {where}: <{element.tag}> has no {attribute}")
    try:
        value = float(raw)
    except ValueError:
        raise CameraFileError(f"{path}: {where}: {attribute}={raw!r} is not a number") from None
    if not np.isfinite(value):
        raise CameraFileError(f"{path}: {where}: {attribute}={raw!r} is not finite")
    return value


def qca_camera(path: Path, el: Any, fps: float) -> tuple[Camera, np.ndarray]:
    """One active <camera> of a .qca: the camera (OpenCV pixels, metres, world-to-camera)
    and QTM's rotation matrix M as written (for the convention check)."""
    name = str(el.get("serial") or "").strip()
    where = f"camera {name or '(no serial)'}"
    if not name:
        raise CameraFileError(f"{path}: a <camera> has no serial to name it by")
    if el.get("viewrotation", "0") not in ("0", "0.0", ""):
        raise CameraFileError(
            f"{path}: {where}: viewrotation={el.get('viewrotation')}: images turned in QTM are not supported; "
            "set the camera's view rotation to 0 in QTM, recalibrate and export again"
        )
    parts = {tag: el.find(tag) for tag in ("fov_video", "transform", "intrinsic")}
    missing = [tag for tag, found in parts.items() if found is None]
    if missing:
        raise CameraFileError(f"{path}: {where}: no <{'>, <'.join(missing)}>: not a QTM calibration export")
    fov, transform, intrinsic = parts["fov_video"], parts["transform"], parts["intrinsic"]

    def num(element: Any, attribute: str, default: float | None = None) -> float:
        return qca_number(path, where, element, attribute, default)

    left, top = num(fov, "left"), num(fov, "top")
    resolution = str(el.get("video_resolution") or f"{QCA_SENSOR_LINES:.0f}p")
    match = re.fullmatch(r"(\d+)p", resolution)
    if match is None or int(match.group(1)) <= 0:
        raise CameraFileError(f"{path}: {where}: video_resolution={resolution!r}: expected lines and 'p', e.g. 1080p")
    scale = int(match.group(1)) / QCA_SENSOR_LINES
    w, h = (num(fov, "right") - left + 1), (num(fov, "bottom") - top + 1)  # inclusive bounds, sensor pixels
    size = (round(w * scale), round(h * scale))
    fu = num(intrinsic, "focalLengthU") / QCA_SUBPIXELS
    fv_raw = intrinsic.get("focalLengthV")
    fv = (
        fu / num(intrinsic, "pixelAspectRatio", 1.0)
        if fv_raw is None
        else num(intrinsic, "focalLengthV") / QCA_SUBPIXELS
    )
    cu = num(intrinsic, "centerPointU") / QCA_SUBPIXELS - left
    cv = num(intrinsic, "centerPointV") / QCA_SUBPIXELS - top

    def central(u: float, v: float) -> bool:
        return abs(u - w / 2) < CENTRAL_SHARE * w and abs(v - h / 2) < CENTRAL_SHARE * h

    if not central(cu, cv):
        raw = central(num(intrinsic, "centerPointU") - left, num(intrinsic, "centerPointV") - top)
        raise CameraFileError(
            f"{path}: {where}: the principal point ({cu:.1f}, {cv:.1f}) px, read in QTM's 1/64-pixel units, lies "
            f"far from the centre of the {w:.0f} x {h:.0f} image"
            + (
                "; read as whole pixels it lies near it: this file holds pixels, not QTM's sub-pixel units"
                if raw
                else ""
            )
        )
    K = np.array([[fu * scale, 0.0, cu * scale], [0.0, fv * scale, cv * scale], [0.0, 0.0, 1.0]])
    dist = (
        np.array(
            [
                num(intrinsic, "radialDistortion1", 0.0),
                num(intrinsic, "radialDistortion2", 0.0),
                num(intrinsic, "tangentalDistortion1", 0.0),
                num(intrinsic, "tangentalDistortion2", 0.0),
                num(intrinsic, "radialDistortion3", 0.0),
            ]
        )
        / QCA_SUBPIXELS
    )
    M = np.array([[num(transform, f"r{i}{j}") for j in (1, 2, 3)] for i in (1, 2, 3)])
    M = rotation(path, f"{where}: the rotation r11..r33", M)
    centre_mm = np.array([num(transform, axis) for axis in ("x", "y", "z")])
    R = CV_FROM_QTM @ M
    t = -R @ centre_mm * UNIT_M["mm"]
    return camera(path, name, size, K, dist, R, t, "m", fps), M


def read_qca(path: Path, fps: float) -> CameraSet:
    """A Qualisys QTM calibration export (module docstring): its active cameras, named by
    serial. QTM writes millimetres and camera positions; a file whose numbers say otherwise
    (metres, pixels, transposed rotations) is refused with what they look like."""
    import defusedxml.ElementTree as SafeET
    from defusedxml import DefusedXmlException

    try:
        root = SafeET.parse(str(path)).getroot()
    except (SafeET.ParseError, DefusedXmlException) as exc:
        raise CameraFileError(f"{path}: not a QTM calibration (.qca XML): {exc}") from None
    calibration = root if root.tag == "calibration" else root.find("calibration")
    if calibration is None:
        raise CameraFileError(f"{path}: no <calibration> element: not a QTM calibration export (.qca)")
    found = [qca_camera(path, el, fps) for el in calibration.findall("cameras/camera") if el.get("active", "1") == "1"]
    if not found:
        raise CameraFileError(f"{path}: no active <camera> in <calibration><cameras>")
    cams = [c for c, _ in found]
    farthest_mm = max(float(np.linalg.norm(c.center_world)) for c in cams) / UNIT_M["mm"]
    if len(cams) > 1 and farthest_mm < MIN_RIG_MM:
        raise CameraFileError(
            f"{path}: every camera sits within {farthest_mm:.2f} mm of the origin: QTM writes millimetres, and "
            "this file looks like metres; export it from QTM again"
        )
    transposed = [
        Camera(c.name, c.size_wh, c.fps, c.K, c.dist, CV_FROM_QTM @ M.T, -CV_FROM_QTM @ M.T @ c.center_world)
        for c, M in found
    ]
    seen, seen_transposed = cameras_facing(cams), cameras_facing(transposed)
    if seen < len(cams) and seen_transposed > seen:
        raise CameraFileError(
            f"{path}: read as QTM writes them (r11 r12 r13 the first row), {len(cams) - seen} of {len(cams)} cameras "
            f"look away from where the others look, and with the matrices transposed "
            f"{len(cams) - seen_transposed}: this file's rotations look transposed (written column by column); "
            "export it from QTM again"
        )
    return camera_set(path, cams)


def import_cameras(
    path: Path,
    fmt: Format | None = None,
    unit: Unit = "m",
    convention: Convention = "world-to-camera",
    fps: float = 100.0,
) -> CameraSet:
    """A camera set from another tool's file (CameraFileError says why not). A .qca fixes its
    own unit and convention (mm, QTM's poses): `unit` and `convention` apply to the others."""
    if not path.is_file():
        raise CameraFileError(f"{path} does not exist")
    fmt = fmt or format_of(path)
    if fmt == "qca":
        return read_qca(path, fps)
    reader: Callable[[Path, Unit, Convention, float], CameraSet] = {"opencv": read_opencv, "toml": read_toml}[fmt]
    return reader(path, unit, convention, fps)


def export_cameras(cams: CameraSet, path: Path, fmt: Format | None = None) -> None:
    """`cams` as another tool's file: metres, world-to-camera poses."""
    fmt = fmt or format_of(path)
    if fmt not in EXPORT_FORMATS:
        raise CameraFileError(f"{path}: cannot write {fmt}: export as {' or '.join(EXPORT_FORMATS)}")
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
