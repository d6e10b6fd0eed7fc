"""Which footage and cameras a show may open. A show spec comes over the API, so its paths
and URLs are a client's words: recorded footage must lie in the data folder, the cache (the
demo's footage) or a folder the operator lists in VFS_SOURCE_ROOTS; a live camera must be a
device index or a URL the operator lists in VFS_LIVE_SOURCES. Otherwise the console would
read any file the server can, or fetch any URL from inside the venue's network."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from app.console.show_spec import LiveSourceSpec, RecordedSourceSpec


class SourcePolicyError(ValueError):
    """A source the operator has not allowed; the message says which setting allows it."""


def inside(path: Path, roots: Sequence[Path]) -> bool:
    """Whether `path`, symbolic links resolved, lies in one of `roots`."""
    real = path.resolve()
    return any(real.is_relative_to(r.resolve()) for r in roots)


def check_source(
    source: RecordedSourceSpec | LiveSourceSpec, roots: Sequence[Path], live_allowed: Sequence[str]
) -> None:
    """SourcePolicyError naming the first camera whose source is not allowed."""
    if isinstance(source, RecordedSourceSpec):
        for what, paths in (("footage", source.paths), ("background", source.backgrounds)):
            for cam, given in paths.items():
                if not inside(Path(given), roots):
                    raise SourcePolicyError(
                        f"camera {cam}: the {what} {given!r} is outside the data folder; put it there, or list its "
                        "folder in VFS_SOURCE_ROOTS"
                    )
        return
    for cam, given in source.backgrounds.items():
        if not inside(Path(given), roots):
            raise SourcePolicyError(
                f"camera {cam}: the background {given!r} is outside the data folder; capture it with the console "
                "(POST /api/sources/background) or list its folder in VFS_SOURCE_ROOTS"
            )
    for cam, device in source.devices.items():
        if device.isdigit() and len(device) <= 3:
            continue
        if "*" not in live_allowed and device not in live_allowed:
            raise SourcePolicyError(
                f"camera {cam}: live source {device!r} is not a device index nor listed in VFS_LIVE_SOURCES "
                "(the operator lists the URLs a show may open)"
            )
