"""The body fit (estimator/body_fit.py, app/body_fit.py, `vfs body fit`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.body_fit import fit_body
from app.cache import anny_model_path, cached_body
from app.console.settings import get_settings
from app.video import frame_sets, read_frames
from estimator.body import Phenotype, PhenotypeModel
from estimator.body_fit import ShapeTransfer
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary, for_body


@pytest.fixture(scope="module")
def model() -> PhenotypeModel:
    return PhenotypeModel(anny_model_path(get_settings().cache_dir))


def test_the_model_gives_the_bodies_that_build_body_gives(model: PhenotypeModel, body) -> None:
    verts, skeleton = model.geometry(body.phenotype)
    assert np.array_equal(verts, body.full.vertices)
    assert np.array_equal(skeleton.rest_offsets, body.skeleton.rest_offsets)


def test_the_shape_transfer_gives_the_matching_mesh_back_and_follows_the_phenotype(model: PhenotypeModel, body) -> None:
    transfer = ShapeTransfer(body.full, body.match)
    assert np.abs(transfer.shaped(body.full.vertices).vertices - body.match.vertices).max() < 1e-9
    tall, _ = model.geometry(replace(body.phenotype, height=0.8))
    shaped = transfer.shaped(tall).vertices
    # The matching mesh of a taller body is taller by about what its full mesh is.
    ratio = shaped[:, 1].max() / body.match.vertices[:, 1].max()
    assert ratio == pytest.approx(tall[:, 1].max() / body.full.vertices[:, 1].max(), rel=0.01)


def test_a_dictionary_put_on_another_body_keeps_its_angles_and_scales_its_hips(console_stage) -> None:
    d = PostureDictionary.load(console_stage.dictionary_path)
    other, _ = cached_body(get_settings().cache_dir, Phenotype(height=0.7))
    moved = for_body(d, other.skeleton, 1.2)
    assert np.array_equal(moved.rotations, d.rotations)
    assert np.allclose(moved.root_height, 1.2 * d.root_height)
    assert not np.allclose(moved.joints_body, d.joints_body)


def test_the_body_fit_recovers_a_known_phenotype_from_synthetic_footage(console_stage, body) -> None:
    """The console stage is rendered with the default body. Started from a body 18 cm
    taller and heavier, one round of the fit of height and weight on its first 2 s comes back to the
    truth within 0.05 on height (about 2.5 cm of stature) and 0.15 on weight, says so
    within its certainty ranges, and the silhouettes fit better than with the start body."""
    cache = get_settings().cache_dir
    start, _ = cached_body(cache, replace(body.phenotype, height=0.85, weight=0.8))
    d = for_body(PostureDictionary.load(console_stage.dictionary_path), start.skeleton, start.hb / body.hb)
    footage: Path = console_stage.footage
    cams = console_stage.cameras
    bgs = {c.name: read_frames(footage / f"background_{c.name}.mkv", 30) for c in cams.cameras}
    videos = {c.name: footage / f"{c.name}.mkv" for c in cams.cameras}
    fps = cams.cameras[0].fps
    fitted = fit_body(
        PhenotypeModel(anny_model_path(cache)),
        start,
        d,
        cams,
        EstimatorConfig(),
        bgs,
        lambda: frame_sets(videos, fps),
        seconds=2.0,
        rounds=1,
        sliders=("height", "weight"),
    )
    got = fitted.result.phenotype
    assert abs(got.height - 0.5) <= 0.05, got
    assert abs(got.weight - 0.5) <= 0.15, got
    assert got.gender == start.phenotype.gender and got.age == start.phenotype.age  # not fitted: kept
    assert fitted.result.fitted_score > fitted.result.start_score
    for s in fitted.result.sliders:
        assert s.low <= 0.5 <= s.high, s  # the truth lies in the range it is not sure about
    assert abs(fitted.body.hb - body.hb) < 0.03


def test_the_console_fits_a_body_as_a_job_and_registers_it(tmp_path: Path, console_stage) -> None:
    """POST /api/bodies/fit checks its request at once (a taken name 409, an unknown slider
    or profile 422 naming the field) and then fits on a thread: the job ends done, with the
    phenotype and each slider's range, and the body is registered under its new name."""
    import time

    from app.console.console import Console
    from app.console.settings import Settings
    from tests.console_env import console_client

    console = Console(Settings(data_dir=tmp_path / "data"))
    console_stage.register(console.store)
    request = {
        "name": "fitted",
        "body": "test",
        "dictionary": "test",
        "camera_set": "test",
        "source": console_stage.show_spec()["source"],
        "seconds": 1.5,
        "rounds": 1,
        "sliders": ["height"],
    }
    with console_client(console) as client:
        r = client.post("/api/bodies/fit", json=request | {"name": "test"})
        assert r.status_code == 409 and r.json()["field"] == "name"
        r = client.post("/api/bodies/fit", json=request | {"sliders": ["waist"]})
        assert r.status_code == 422 and "waist" in r.json()["detail"] and r.json()["field"] == "sliders"
        r = client.post("/api/bodies/fit", json=request | {"profile": "fastest"})
        assert r.status_code == 422 and r.json()["field"] == "profile"
        r = client.post("/api/bodies/fit", json=request)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        deadline = time.time() + 300
        while (job := client.get(f"/api/jobs/{job_id}").json())["state"] == "running" and time.time() < deadline:
            time.sleep(0.2)
        assert job["state"] == "done", job
        assert abs(job["result"]["phenotype"]["height"] - 0.5) <= 0.05
        assert set(job["result"]["sliders"]) == {"height"}
        assert job["result"]["phenotype"]["weight"] == 0.5  # not fitted: the start body's
        bodies = {b["name"]: b for b in client.get("/api/bodies").json()}
        assert (
            "fitted" in bodies
            and bodies["fitted"]["meta"]["phenotype"]["height"] == job["result"]["phenotype"]["height"]
        )


def test_vfs_body_fit_names_what_is_missing(tmp_path: Path, console_stage) -> None:
    """A footage folder that is not there, or one without a camera's empty stage: exit 2,
    naming the folder and the camera, before anything is built."""
    import shutil

    from typer.testing import CliRunner

    from app.cli import app

    cams = str(console_stage.footage / "cameras.json")
    runner = CliRunner()
    r = runner.invoke(app, ["body", "fit", "--footage", str(tmp_path / "none"), "--cameras", cams, "--out", "b.npz"])
    assert r.exit_code == 2 and "no such folder" in r.output
    only_videos = tmp_path / "walk-in"
    only_videos.mkdir()
    for c in console_stage.cameras.cameras:
        shutil.copy(console_stage.footage / f"{c.name}.mkv", only_videos)
    r = runner.invoke(app, ["body", "fit", "--footage", str(only_videos), "--cameras", cams, "--out", "b.npz"])
    assert r.exit_code == 2 and "no empty-stage video of camera cam0 (background_cam0.mkv)" in r.output
    assert not (tmp_path / "b.npz").exists()
