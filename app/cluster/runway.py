"""The whole runway as a scenario (configs/scenarios/runway_6cams.yaml): six cameras over
three areas, a walk down the runway and back, rendered once into the cache (as the suite's
footage is) with a dictionary from rehearsals of the same choreography (other gaits and
pose amplitudes, never the frames shown). `make bench-cluster` and the cluster's tests
read it."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from app.cache import cached_body
from app.console.demo import REPO_ROOT, demo_dictionary
from app.synth import render_scenario
from app.video import VIDEO_EXT
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.synth.render import RENDER_VERSION
from estimator.synth.scenario import load_scenario

RUNWAY_SCENARIO = REPO_ROOT / "configs" / "scenarios" / "runway_6cams.yaml"


@dataclass(frozen=True)
class RunwayStage:
    """A rendered runway: its footage folder (`vfs synth`'s layout), body and dictionary."""

    footage: Path
    body: Body
    dictionary_path: Path
    cameras: CameraSet

    def video(self, camera: str) -> Path:
        return self.footage / f"{camera}{VIDEO_EXT}"

    def background(self, camera: str) -> Path:
        return self.footage / f"background_{camera}{VIDEO_EXT}"


def runway_stage(
    cache_dir: Path,
    scenario_path: Path = RUNWAY_SCENARIO,
    echo: Callable[[str], None] = print,
    progress: Callable[[int, int], None] | None = None,
) -> RunwayStage:
    """The runway of `scenario_path`, rendered into `cache_dir`/runway/<name> the first time
    (minutes: six cameras) and read from there after, while the scenario and the renderer
    are unchanged."""
    scenario, base_dir = load_scenario(scenario_path)
    body, _ = cached_body(cache_dir, scenario.body.phenotype(), scenario.body.match_faces)
    folder = cache_dir / "runway" / scenario.name
    what = json.dumps([scenario.model_dump(mode="json"), RENDER_VERSION], sort_keys=True)
    key = hashlib.sha256(what.encode()).hexdigest()
    stamp = folder / "synth.json"
    summary = json.loads(stamp.read_text()) if stamp.is_file() else {}
    if summary.get("scenario_key") != key:
        echo(f"rendering {scenario.name} once into {folder} (six cameras: several minutes on 2 cores) ...")
        summary = render_scenario(scenario, base_dir, body, folder, progress)
        summary["scenario_key"] = key
        stamp.write_text(json.dumps(summary, indent=2) + "\n")
    dictionary = demo_dictionary(body, scenario, base_dir, folder / "dictionary.npz")
    return RunwayStage(folder, body, dictionary, CameraSet.load(folder / "cameras.json"))
