"""The Dockerfile stays in step with the Makefile's install steps (no Docker daemon in CI)."""

from __future__ import annotations

import re

from tests.conftest import REPO


def test_dockerfile_matches_the_makefile() -> None:
    docker = (REPO / "Dockerfile").read_text()
    make = (REPO / "Makefile").read_text()
    debian = re.search(r"^DEBIAN_PACKAGES := (.+)$", make, re.M)
    assert debian is not None
    runtime = docker.split("AS runtime", 1)[1]
    for pkg in debian.group(1).split():
        if pkg != "chromium":  # only the browser tests need it
            assert pkg in runtime, f"the runtime image lacks {pkg}, which the Makefile installs"
    assert "pip install -q ." in docker
    for folder in ("web", "configs", "app", "estimator"):
        assert f"COPY {folder} ./{folder}" in runtime
    assert 'CMD ["vfs", "serve"]' in docker
    assert "PYOPENGL_PLATFORM=osmesa" in docker and "VFS_HOST=0.0.0.0" in docker
