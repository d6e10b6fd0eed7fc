"""Schemathesis against a live `vfs serve` (marker `fuzz`, about two minutes): generated
requests, valid and invalid, to every operation of the OpenAPI schema. No answer may be a
5xx or lie outside the schema (status codes, content types, bodies, headers).

One check is left out: `positive_data_acceptance` expects every schema-valid request to be
accepted, but the console answers 422 for requests the schema cannot describe as wrong
(footage that does not exist, areas naming unknown cameras, a BVH file that does not parse).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from app.console.store import Store
from tests.conftest import needs_gl
from tests.console_env import ServerProcess, Stage

pytestmark = [pytest.mark.fuzz, needs_gl]
SCHEMATHESIS = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
BUDGET_S = 90


@pytest.fixture(scope="module")
def stage(console_stage: Stage) -> Stage:
    return console_stage


@pytest.mark.skipif(SCHEMATHESIS is None, reason="schemathesis is not installed (make test installs it)")
def test_no_server_error_and_nothing_outside_the_schema(tmp_path: Path, stage: Stage) -> None:
    data = tmp_path / "data"
    store = Store(data / "vfs.sqlite")
    stage.register(store)  # body, dictionary and camera set "test": the fuzz reaches past the 404s
    store.create_show("fuzz", stage.show_spec(loop=False))
    store.close()
    server = ServerProcess(data).start()
    try:
        cmd = [
            str(SCHEMATHESIS), "run", f"{server.url}/openapi.json",
            "--checks", "all", "--exclude-checks", "positive_data_acceptance",
            "-H", f"Authorization: Bearer {server.token}",
            "--max-examples", "10", "--max-time", str(BUDGET_S), "--seed", "1",
            "--generation-database", "none", "--request-timeout", "30",
        ]  # fmt: skip
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=BUDGET_S + 120)
    finally:
        server.stop()
    report = tmp_path / "schemathesis.txt"
    report.write_text(run.stdout + run.stderr + "\n--- vfs serve ---\n" + server.output())
    summary = run.stdout[run.stdout.rfind("SUMMARY") :] if "SUMMARY" in run.stdout else run.stdout[-3000:]
    print(summary)
    assert run.returncode == 0, f"schemathesis found problems (all of it in {report}):\n{run.stdout[:12000]}"
