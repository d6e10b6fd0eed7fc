"""The demo show on the synthetic stage: what `make demo` / `vfs demo` prepares and runs.

Prepared once and cached under the cache folder: the default body, the footage of
`configs/scenarios/pair0_short.yaml` (2 cameras, 100 fps), and a dictionary built from
*other* performances of the same choreography (other gaits, pose amplitudes and jitter, never
the frames shown), as a studio would record the model rehearsing. Each is registered in the
console's database under the name "demo".
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable
from pathlib import Path

from app.cache import cached_body
from app.console.settings import Settings
from app.console.show_spec import RecordedSourceSpec, ShowSpec
from app.console.store import Store
from app.synth import render_scenario
from app.video import VIDEO_EXT
from estimator.body import Body, body_cache_key
from estimator.camera import CameraSet
from estimator.dictionary import build_dictionary
from estimator.skeleton import DEFAULT_POSTURE_JOINTS
from estimator.synth.scenario import GaitConfig, Scenario, load_scenario, motion_for

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
DEMO_SCENARIO = REPO_ROOT / "configs" / "scenarios" / "pair0_short.yaml"
#: The demo stages by number of cameras: the area's pair, or the pair and the one facing it.
DEMO_SCENARIOS = {2: DEMO_SCENARIO, 4: REPO_ROOT / "configs" / "scenarios" / "pair0_short_4cams.yaml"}
DEMO_DICTIONARY_VERSION = 1
# Rehearsals: (speed m/s, stride s, arm swing deg, pose gain, pose jitter deg, seed).
REHEARSALS = [(1.0, 1.1, 13.0, 0.9, 3.0, 101), (1.2, 0.95, 19.0, 1.1, 3.0, 102), (1.1, 1.0, 16.0, 1.0, 4.0, 103)]


def rehearsals(scenario: Scenario) -> list[Scenario]:
    """Other performances of the scenario's choreography, for its dictionary."""
    proc = scenario.motion.procedural
    if proc is None:
        raise ValueError(f"scenario {scenario.name} is not procedural: build its dictionary from BVH recordings")
    out = []
    for v, s, a, gain, jitter, seed in REHEARSALS:
        gait = GaitConfig(speed_mps=v, stride_s=s, arm_swing_deg=a)
        p = proc.model_copy(update={"gait": gait, "pose_gain": gain, "pose_jitter_deg": jitter, "pose_seed": seed})
        out.append(
            scenario.model_copy(
                update={
                    "name": f"{scenario.name}-rehearsal{seed}",
                    "duration_s": None,
                    "motion": scenario.motion.model_copy(update={"procedural": p}),
                }
            )
        )
    return out


def demo_dictionary(body: Body, scenario: Scenario, base_dir: Path, path: Path) -> Path:
    # The rehearsals depend on the choreography and the body, not on the cameras that watch it.
    what = [scenario.motion.model_dump(mode="json"), scenario.body.model_dump(mode="json")]
    key = hashlib.sha256(json.dumps([what, REHEARSALS, DEMO_DICTIONARY_VERSION]).encode()).hexdigest()
    stamp = path.with_suffix(".key")
    if path.is_file() and stamp.is_file() and stamp.read_text() == key:
        return path
    motions = [motion_for(r, body.skeleton, body.hb, base_dir).resample(60.0) for r in rehearsals(scenario)]
    d = build_dictionary(body.skeleton, motions, DEFAULT_POSTURE_JOINTS, math.radians(7.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    d.save(path)
    stamp.write_text(key)
    log.info("demo dictionary: %d prototypes", d.num_prototypes)
    return path


def prepare_demo(
    settings: Settings,
    store: Store,
    echo: Callable[[str], None],
    progress: Callable[[int, int], None] | None = None,
    cameras: int = 2,
) -> ShowSpec:
    """Build or read from the cache everything the demo show needs (its stage of 2 or 4
    cameras); register it; return its spec: the best profile, posture on every frame,
    degrading to every 4th when the fit cannot keep up."""
    if cameras not in DEMO_SCENARIOS:
        raise ValueError(f"the demo stage has {' or '.join(map(str, DEMO_SCENARIOS))} cameras, not {cameras}")
    scenario, base_dir = load_scenario(DEMO_SCENARIOS[cameras])
    phenotype = scenario.body.phenotype()
    if not (settings.cache_dir / "bodies" / (body_cache_key(phenotype, scenario.body.match_faces) + ".npz")).is_file():
        echo("building the default body once (MakeHuman data from the anny wheel on PyPI; about 40 s) ...")
    body, body_path = cached_body(settings.cache_dir, phenotype, scenario.body.match_faces)
    store.put_asset("body", "demo", body_path, {"phenotype": scenario.body.model_dump()})
    footage = settings.cache_dir / "demo" / scenario.name
    if not (footage / "synth.json").is_file():
        echo(f"rendering the demo footage once into {footage} (about a minute per camera on 2 cores) ...")
        render_scenario(scenario, base_dir, body, footage, progress)
    # The same choreography on either stage: one dictionary serves both.
    dict_path = demo_dictionary(body, scenario, base_dir, settings.cache_dir / "demo" / "dictionary_demo.npz")
    store.put_asset("dictionary", "demo", dict_path, {"from": "rehearsals of " + scenario.name})
    cams = CameraSet.load(footage / "cameras.json")
    stage = "demo" if cameras == 2 else f"demo-{cameras}cams"
    store.put_camera_set(stage, cams.to_dict())
    paths = {c.name: str(footage / f"{c.name}{VIDEO_EXT}") for c in cams.cameras}
    return ShowSpec(
        name=stage,
        body="demo",
        dictionary="demo",
        camera_set=stage,
        source=RecordedSourceSpec(kind="recorded", paths=paths, loop=True, preload=True),
        profile="best",
        posture_every=1,
        max_posture_every=4,
    )
