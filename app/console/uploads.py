"""What an upload may cost: zip archives unpacked within limits on file count, unpacked size
and compression ratio, into a folder that is removed again on every failure. Called from
the routes' worker threads, never on the event loop."""

from __future__ import annotations

import shutil
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO


class UploadError(Exception):
    """An upload refused: `status` 413 (over a limit) or 422 (not what was asked for)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = status, message


#: Above this unpacked size a member's compression ratio is checked (small text files such as
#: board.json may compress well; images and videos do not).
RATIO_CHECKED_BYTES = 1 << 20


@dataclass(frozen=True)
class UploadLimits:
    """Upload bounds (Settings.upload_* in MB). `max_ratio` refuses a zip bomb before any
    byte is written: board images and videos compress to little less than their size."""

    max_bytes: int
    max_unpacked_bytes: int
    max_files: int
    max_ratio: float = 50.0


def file_size(f: BinaryIO) -> int:
    f.seek(0, 2)
    size = f.tell()
    f.seek(0)
    return size


def check_archive(zf: zipfile.ZipFile, limits: UploadLimits) -> list[zipfile.ZipInfo]:
    """The members to unpack, or an UploadError (413 for a limit, 422 for a bad layout) naming
    the first problem: unsafe paths, a name that is both a file and a folder, too many files,
    too large unpacked, too compressed."""
    members = [i for i in zf.infolist() if not i.is_dir()]
    if len(members) > limits.max_files:
        raise UploadError(413, f"the archive holds {len(members)} files; at most {limits.max_files} are accepted")
    files: set[PurePosixPath] = set()
    for info in zf.infolist():
        parts = PurePosixPath(info.filename)
        if info.filename.startswith("/") or "\\" in info.filename or ".." in parts.parts or ":" in info.filename:
            raise UploadError(422, f"the archive holds an unsafe path such as {info.filename!r}")
        if not info.is_dir():
            files.add(parts)
    for path in files:
        for parent in path.parents:
            if parent in files:
                raise UploadError(422, f"the archive holds {str(parent)!r} both as a file and as a folder")
    unpacked = sum(i.file_size for i in members)
    if unpacked > limits.max_unpacked_bytes:
        raise UploadError(
            413,
            f"the archive unpacks to {unpacked / 2**20:.0f} MB; at most {limits.max_unpacked_bytes // 2**20} MB "
            "are accepted (VFS_UPLOAD_UNPACKED_MB)",
        )
    for i in members:
        if i.file_size > RATIO_CHECKED_BYTES and i.file_size > limits.max_ratio * max(i.compress_size, 1):
            raise UploadError(
                413,
                f"{i.filename} is compressed {i.file_size / max(i.compress_size, 1):.0f} times; images and videos "
                f"are not (refused as a zip bomb; at most {limits.max_ratio:.0f} times)",
            )
    return members


def unpack(source: BinaryIO, folder: Path, limits: UploadLimits) -> None:
    """Unpack the zip in `source` into `folder` (created; removed again if anything fails)."""
    if file_size(source) > limits.max_bytes:
        raise UploadError(413, f"the archive is larger than {limits.max_bytes // 2**20} MB (VFS_UPLOAD_MB)")
    try:
        with zipfile.ZipFile(source) as zf:
            members = check_archive(zf, limits)
            with removed_on_failure(folder):
                written = 0
                for info in members:
                    target = folder / info.filename
                    target.parent.mkdir(parents=True, exist_ok=True)
                    with zf.open(info) as src, target.open("wb") as dst:
                        while chunk := src.read(1 << 20):
                            written += len(chunk)
                            if written > limits.max_unpacked_bytes:  # a header that lied about sizes
                                raise UploadError(413, "the archive unpacks to more than it declares")
                            dst.write(chunk)
    except zipfile.BadZipFile:
        raise UploadError(422, "the upload is not a zip archive (zip the folder of board images)") from None


@contextmanager
def removed_on_failure(folder: Path) -> Iterator[Path]:
    """`folder`, created; removed with everything in it when the block raises."""
    folder.mkdir(parents=True, exist_ok=False)
    try:
        yield folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
