"""Command-line errors: non-zero exit and a message that says what was wrong."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli import app
from estimator.config import ConfigError, EstimatorConfig, load_config
from tests.conftest import REPO

runner = CliRunner()


def test_estimate_with_a_missing_body(tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "estimate",
            "--body",
            str(tmp_path / "nope.npz"),
            "--dictionary",
            "d.npz",
            "--cameras",
            "c.json",
            "--videos",
            "cam0.mkv",
            "--out",
            str(tmp_path / "e.jsonl"),
        ],
    )
    assert r.exit_code == 2
    assert "vfs body build" in r.output


def test_estimate_with_an_unknown_observe_plan(tmp_path: Path) -> None:
    args = ["estimate", "--body", "b.npz", "--dictionary", "d.npz", "--cameras", "c.json", "--videos", "cam0.mkv"]
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "e.jsonl"), "--observe", "gpu"])
    assert r.exit_code == 2
    assert "--observe gpu: choose process, thread or inline" in r.output
    assert not (tmp_path / "e.jsonl").exists()


def test_evaluate_rejects_other_files(tmp_path: Path) -> None:
    gt = tmp_path / "gt.jsonl"
    gt.write_text(json.dumps({"frame": 0, "joints": {"Hips": [0, 0, 0]}}) + "\n")
    est = tmp_path / "e.jsonl"
    est.write_text("{not json\n")
    r = runner.invoke(app, ["evaluate", "--estimates", str(est), "--ground-truth", str(gt)])
    assert r.exit_code == 2
    assert "not valid JSON" in r.output


def test_dictionary_build_without_files(tmp_path: Path) -> None:
    r = runner.invoke(app, ["dictionary", "build", "--bvh", str(tmp_path / "none"), "--out", str(tmp_path / "d.npz")])
    assert r.exit_code == 2
    assert "no such file or folder" in r.output


def test_config_errors_name_the_field(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("search: {n_candidates: 0, shift_px: -1}\nrenderer: opengl\n")
    try:
        load_config(p)
    except ConfigError as exc:
        msg = str(exc)
    else:
        raise AssertionError("invalid config accepted")
    assert "search.n_candidates" in msg and "search.shift_px" in msg and "renderer" in msg
    assert load_config(None, posture_every=1).posture_every == 1
    p.write_text("global_pass: {rep_faces: 50}\n")
    with pytest.raises(ConfigError, match=r"global_pass.rep_faces.*>= 100 faces"):
        load_config(p)
    p.write_text("global_pass: {rep_faces: 0}\n")
    assert load_config(p).global_pass.rep_faces == 0


def test_a_config_of_the_flat_search_layout_says_where_each_setting_went(tmp_path: Path) -> None:
    """The settings `search` held before it was split into search, heading, global_pass and
    beyond are refused with their new names, not silently ignored."""
    p = tmp_path / "old.yaml"
    p.write_text("search: {similarity: iou, blend_candidates: 5, global_margin: 0.05, heading: free}\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    for old, new in [
        ("blend_candidates", "beyond.blend_candidates"),
        ("global_margin", "global_pass.margin"),
        ("heading", "heading.mode"),
    ]:
        assert f"search.{old} is now {new}" in msg
    assert "search.similarity" not in msg


def test_the_paper_profile_shows_the_defaults() -> None:
    from estimator.config import EstimatorConfig
    from tests.conftest import REPO

    assert load_config(REPO / "configs" / "profiles" / "paper.yaml") == EstimatorConfig()


def test_the_outlines_ablation_changes_only_the_similarity() -> None:
    """configs/ablations/outlines.yaml (the contour term's best measured settings) loads and
    differs from the defaults in the three similarity settings alone."""
    from estimator.config import EstimatorConfig
    from tests.conftest import REPO

    got = load_config(REPO / "configs" / "ablations" / "outlines.yaml")
    search = {"similarity": "iou", "contour_weight": 0.5, "contour_px": 8}
    default = EstimatorConfig()
    assert got == default.model_copy(update={"search": default.search.model_copy(update=search)})


def test_the_arms_ablation_adds_only_arm_recombination() -> None:
    """configs/ablations/arms.yaml is the outlines' config plus `beyond.arm_donors` alone."""
    from tests.conftest import REPO

    outlines = load_config(REPO / "configs" / "ablations" / "outlines.yaml")
    got = load_config(REPO / "configs" / "ablations" / "arms.yaml")
    assert got == outlines.model_copy(update={"beyond": outlines.beyond.model_copy(update={"arm_donors": 30})})


def test_the_profiles_and_ablations_add_one_step_each() -> None:
    """Each measured step is one file: configs/ablations/blend.yaml is
    configs/ablations/arms.yaml plus blending (`beyond.blend_candidates` 5, the best
    profile's version 1); spread.yaml adds the dictionary's arms (`beyond.arm_spread` 24,
    `arm_near` 12); the best profile's version 2 adds the searched start, and
    version 3 runs the arms' full search once every 0.1 s on
    consecutive posture frames and carries the arms between (configs/ablations/ungated.yaml);
    version 4 runs the full search only where the winner is in doubt; gated.yaml runs
    version 2's steps beyond the dictionary only there; carried.yaml carries version 3's
    arms at any posture interval, and carried_often.yaml searches them in full twice as often;
    stop_when_clear.yaml ends version 4's steps where they leave the fit clear."""
    from tests.conftest import REPO

    def beyond(cfg: EstimatorConfig, **changes: object) -> EstimatorConfig:
        return cfg.model_copy(update={"beyond": cfg.beyond.model_copy(update=changes)})

    arms = load_config(REPO / "configs" / "ablations" / "arms.yaml")
    blend = load_config(REPO / "configs" / "ablations" / "blend.yaml")
    spread = load_config(REPO / "configs" / "ablations" / "spread.yaml")
    assert blend == beyond(arms, blend_candidates=5)
    assert spread == beyond(blend, arm_spread=24, arm_near=12)
    best = load_config(REPO / "configs" / "profiles" / "best.yaml")
    v2 = spread.model_copy(update={"initial_posture": "search"})
    v3 = load_config(REPO / "configs" / "ablations" / "ungated.yaml")
    assert v3 == beyond(v2, full_every_s=0.1)
    assert best == beyond(v3, clear_score=0.8)
    assert load_config(REPO / "configs" / "ablations" / "gated.yaml") == beyond(v2, clear_score=0.8)
    carried = load_config(REPO / "configs" / "ablations" / "carried.yaml")
    assert carried == beyond(v3, carry_within_s=1.0)
    assert load_config(REPO / "configs" / "ablations" / "carried_often.yaml") == beyond(carried, full_every_s=0.05)
    assert load_config(REPO / "configs" / "ablations" / "stop_when_clear.yaml") == beyond(best, stop_when_clear=True)


def test_evaluate_suite_checks_its_estimator_config_before_any_work(tmp_path: Path) -> None:
    work = tmp_path / "work"
    r = runner.invoke(app, ["evaluate-suite", "--work", str(work), "--config", str(tmp_path / "nope.yaml")])
    assert r.exit_code == 2 and "does not exist" in r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("search:\n  global_split: perhaps\n")
    r = runner.invoke(app, ["evaluate-suite", "--work", str(work), "--config", str(bad)])
    assert r.exit_code == 2 and "global_split" in r.output
    assert not work.exists()


def test_evaluate_suite_refuses_a_work_folder_another_run_holds(tmp_path: Path) -> None:
    """Two runs in one work folder would write the same estimates files at once: the second
    stops with the holder's pid, before it writes anything; the lock goes with its holder."""
    import subprocess
    import sys

    from app.suite import work_folder_lock

    work = tmp_path / "work"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from app.suite import work_folder_lock\n"
            f"with work_folder_lock(Path({str(work)!r})):\n    print('held', flush=True); time.sleep(600)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        r = runner.invoke(app, ["evaluate-suite", "--work", str(work), "--procedural"])
        assert r.exit_code == 2
        assert f"in use by another `vfs evaluate-suite` (pid {holder.pid})" in r.output
        assert "another --work" in r.output
        assert sorted(p.name for p in work.iterdir()) == [".suite.lock"]
    finally:
        holder.kill()
        holder.wait()
    with work_folder_lock(work):  # free again once its holder is gone, however it ended
        pass


def test_a_work_folder_copied_with_hard_links_has_a_lock_of_its_own(tmp_path: Path) -> None:
    """`cp -al` (the way to keep a work folder's renders for another run) links the lock
    file too: a run in the copy takes a lock of its own, while the original stays held."""
    import os

    from app.suite import WorkFolderBusyError, work_folder_lock

    original, copy = tmp_path / "w", tmp_path / "w-copy"
    with work_folder_lock(original):
        pass
    copy.mkdir()
    os.link(original / ".suite.lock", copy / ".suite.lock")
    with work_folder_lock(original):
        with work_folder_lock(copy):  # not refused: the copy's lock is no longer the original's
            assert (copy / ".suite.lock").stat().st_nlink == 1
        with pytest.raises(WorkFolderBusyError), work_folder_lock(original):  # still held by this run
            pass


def test_evaluate_suite_names_the_sequences_it_has(tmp_path: Path) -> None:
    """--sequences with a name the protocol lacks: exit 2 naming it and the suite's own,
    before anything is rendered."""
    work = tmp_path / "work"
    r = runner.invoke(
        app, ["evaluate-suite", "--work", str(work), "--procedural", "--sequences", "S-M1-seq0", "--sequences", "X-M9"]
    )
    assert r.exit_code == 2, r.output
    assert "X-M9 not in the procedural suite" in r.output and "H-M4-seq1" in r.output
    assert sorted(p.name for p in work.iterdir()) == [".suite.lock"]


def test_evaluate_suite_vary_parts_reaches_the_suite(tmp_path: Path, monkeypatch) -> None:
    """--vary-parts runs the varied-copies protocol with its dictionaries varied from the
    parts only, in a default work folder of its own; without it the suite file's setting
    holds."""
    got: list[tuple[str, str, Path]] = []
    monkeypatch.setattr(
        "app.suite.run_suite",
        lambda cfg, work, *a, **k: got.append((a[4], cfg.dictionary.varied, work)),
    )
    monkeypatch.setenv("VFS_CACHE_DIR", str(tmp_path))
    suite = tmp_path / "suite.yaml"  # its recordings' folder exists, with or without ../shared
    text = (REPO / "configs" / "suite.yaml").read_text()
    suite.write_text(text.replace("mocap_dir: ../../shared/data/mocap", "mocap_dir: mocap"))
    (tmp_path / "mocap").mkdir()
    for args in (["--protocol", "varied-copies"], ["--vary-parts"], ["--procedural"]):
        r = runner.invoke(app, ["evaluate-suite", "--suite", str(suite), *args])
        assert r.exit_code == 0, r.output
    assert [(p, v) for p, v, _ in got] == [
        ("varied-copies", "performance"),
        ("varied-copies", "parts"),
        ("procedural", "performance"),
    ]
    assert got[1][2].name == got[0][2].name + "-parts"
    assert got[0][2].name == "runway-varied-copies-4cams" and got[2][2].name == "runway-procedural-4cams"


def test_evaluate_suite_refuses_an_unknown_or_contradictory_protocol() -> None:
    r = runner.invoke(app, ["evaluate-suite", "--protocol", "copies"])
    assert r.exit_code == 2 and "choose one of held-out, varied-copies, procedural" in r.output
    r = runner.invoke(app, ["evaluate-suite", "--protocol", "held-out", "--procedural"])
    assert r.exit_code == 2 and "different protocols: held-out, procedural" in r.output


def test_the_console_on_one_machine_imports_no_ray() -> None:
    """Without --cluster the console runs in one process tree: nothing of Ray (or of the
    cluster's data channel) is imported on that path."""
    import subprocess
    import sys

    code = (
        "import sys, app.cli, app.console.server, app.console.console, app.console.show; "
        "print(sorted(m for m in ('ray', 'zmq', 'app.cluster.runner') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


@pytest.mark.parametrize(
    ("address", "says"),
    [("127.0.0.1:1", "no Ray cluster answers at 127.0.0.1:1"), ("headnode", "give the head's HOST:PORT")],
)
def test_serve_on_a_cluster_that_is_not_there_stops_with_the_reason(address: str, says: str) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install '.[cluster]')")
    r = CliRunner().invoke(app, ["serve", "--cluster", address, "--no-viewer"])
    assert r.exit_code == 2 and says in r.output, r.output


def test_ip_cameras_serve_footage_as_live_streams_that_a_live_source_opens(tmp_path: Path) -> None:
    """`vfs ip-cameras FOOTAGE`: every camera's video as an MJPEG stream, and the live source
    it prints opens in `LiveSource` and delivers that camera's frames; a folder without
    videos is exit 2 with the reason."""
    import subprocess
    import sys

    import numpy as np

    from app.console.sources import LiveSource
    from app.video import VIDEO_EXT, open_writer

    for name, level in (("cam0", 40), ("cam1", 200)):
        w = open_writer(tmp_path / f"{name}{VIDEO_EXT}", 100.0, (64, 48))
        for _ in range(5):
            w.write(np.full((48, 64), level, np.uint8))
        w.release()
    (tmp_path / f"background_cam0{VIDEO_EXT}").write_bytes((tmp_path / f"cam0{VIDEO_EXT}").read_bytes())
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "ip-cameras", str(tmp_path), "--port", "0", "--fps", "50"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("serving 2 cameras at 50 fps")
        source = json.loads(proc.stdout.readline())
        assert source["kind"] == "live" and sorted(source["devices"]) == ["cam0", "cam1"]
        for name, level in (("cam0", 40), ("cam1", 200)):
            live = LiveSource(source["devices"][name], 50.0)
            img = live.read()
            live.close()
            assert img is not None and img.shape == (48, 64) and abs(float(img.mean()) - level) < 3
    finally:
        proc.terminate()
        proc.wait(10)
    empty = tmp_path / "empty"
    empty.mkdir()
    r = runner.invoke(app, ["ip-cameras", str(empty)])
    assert r.exit_code == 2 and "holds no camera videos" in r.output
