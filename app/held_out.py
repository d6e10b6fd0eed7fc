"""The take-held-out protocol of the benchmark suite: dictionaries from rehearsal takes,
sequences from other takes (show takes) of the same choreography by the same performer.

A show crew records rehearsals; the show is another performance, with its own timing,
amplitude and path. So a subject's dictionary is built from the rehearsal takes of the
contents her sequences perform, and her sequences are chains of time ranges of show takes
(cross-faded where they join). No take is in both: `HeldOutSuiteConfig` refuses a sequence
that plays a rehearsal take, and `rehearsal_files` / `show_files` are what the suite and
its tests compare.

The takes are files `takes_dir / file_pattern.format(content=..., take=...)`; the shared
folder `rehearsals/bandai-namco-2-normal` names them `dataset-2_{content}_normal_{take:03d}.bvh`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from estimator.synth.scenario import BodyConfig, BvhMotionConfig, BvhSegment, RealismConfig, Scenario, StageConfig


class TakeSegment(BaseModel):
    """A time range of one take: `content` (e.g. `walk`), `take` (its number), seconds of
    that take; `turn_deg` turns it about the vertical relative to the heading the previous
    segment ended with (counter-clockwise seen from above)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    content: str = Field(min_length=1)
    take: int = Field(ge=1)
    start_s: float = Field(0.0, ge=0)
    end_s: float | None = Field(None, gt=0)
    turn_deg: float = 0.0


class HeldOutSequence(BaseModel):
    """One tested sequence: show-take segments played one after the other from `start`
    (x, z metres on the stage) turned by `yaw_deg`."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    start: Annotated[list[float], Field(min_length=2, max_length=2)]
    yaw_deg: float = 0.0
    segments: Annotated[list[TakeSegment], Field(min_length=1)]


class HeldOutSuiteConfig(BaseModel):
    """Where the takes are and which are rehearsals, which shows (inclusive ranges of take
    numbers that must not overlap)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    takes_dir: str
    file_pattern: str = "dataset-2_{content}_normal_{take:03d}.bvh"
    rehearsal_takes: Annotated[list[int], Field(min_length=2, max_length=2)] = [1, 8]
    show_takes: Annotated[list[int], Field(min_length=2, max_length=2)] = [9, 12]
    blend_s: float = Field(0.5, ge=0, le=5)
    scenarios: dict[str, Annotated[list[HeldOutSequence], Field(min_length=1)]]

    @model_validator(mode="after")
    def _takes_apart(self) -> HeldOutSuiteConfig:
        (r0, r1), (s0, s1) = self.rehearsal_takes, self.show_takes
        if r0 > r1 or s0 > s1:
            raise ValueError(f"take ranges run first to last: rehearsal_takes {[r0, r1]}, show_takes {[s0, s1]}")
        if r0 <= s1 and s0 <= r1:
            raise ValueError(
                f"rehearsal_takes {[r0, r1]} and show_takes {[s0, s1]} overlap: a take in both would be tested "
                "against a dictionary that holds it"
            )
        for name, seqs in self.scenarios.items():
            for i, seq in enumerate(seqs):
                for seg in seq.segments:
                    if not s0 <= seg.take <= s1:
                        raise ValueError(
                            f"held_out.scenarios.{name}[{i}]: {seg.content} take {seg.take} is not a show take "
                            f"({s0}-{s1}); tested sequences play show takes only"
                        )
        return self

    def take_path(self, content: str, take: int) -> Path:
        return Path(self.takes_dir) / self.file_pattern.format(content=content, take=take)

    def available(self) -> bool:
        return Path(self.takes_dir).is_dir()

    def describe(self) -> str:
        """The protocol in words, for the tables' titles."""
        (r0, r1), (s0, s1) = self.rehearsal_takes, self.show_takes
        return (
            f"held-out: dictionaries from rehearsal takes {r0:03d}-{r1:03d} of the contents performed, "
            f"sequences from show takes {s0:03d}-{s1:03d}"
        )


def contents_performed(cfg: HeldOutSuiteConfig) -> list[str]:
    """The contents the suite's sequences perform, sorted (every subject performs them all)."""
    return sorted({seg.content for seqs in cfg.scenarios.values() for seq in seqs for seg in seq.segments})


def rehearsal_files(cfg: HeldOutSuiteConfig) -> list[Path]:
    """The rehearsal takes of every content performed: a subject's dictionary recordings.
    Raises FileNotFoundError naming the first missing take."""
    r0, r1 = cfg.rehearsal_takes
    files = [cfg.take_path(c, t) for c in contents_performed(cfg) for t in range(r0, r1 + 1)]
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"rehearsal take {f} is missing (held_out.takes_dir, file_pattern)")
    return files


def show_files(cfg: HeldOutSuiteConfig) -> list[Path]:
    """Every take the suite's sequences play, sorted."""
    segments = [seg for seqs in cfg.scenarios.values() for seq in seqs for seg in seq.segments]
    return sorted({cfg.take_path(seg.content, seg.take) for seg in segments})


def held_out_performance(
    cfg: HeldOutSuiteConfig,
    subject: str,
    body: BodyConfig,
    scenario: str,
    index: int,
    stage: StageConfig,
    realism: RealismConfig,
    seed: int,
) -> Scenario:
    """Tested sequence `index` of `scenario` for one subject, with absolute BVH paths.
    Raises FileNotFoundError for a missing take."""
    seq = cfg.scenarios[scenario][index]
    segments = []
    for seg in seq.segments:
        path = cfg.take_path(seg.content, seg.take)
        if not path.is_file():
            raise FileNotFoundError(f"held-out suite, {scenario} sequence {index}: no take {path}")
        segments.append(BvhSegment(path=str(path), start_s=seg.start_s, end_s=seg.end_s, turn_deg=seg.turn_deg))
    motion = BvhMotionConfig(segments=segments, start=seq.start, yaw_deg=seq.yaw_deg, blend_s=cfg.blend_s)
    return Scenario.model_validate(
        {
            "name": f"{subject}-{scenario}-seq{index}",
            "seed": seed,
            "duration_s": None,
            "background_s": 0.5,
            "body": body,
            "motion": {"bvh": motion},
            "stage": stage,
            "realism": realism,
        }
    )
