"""`vfs body fit` and the console's body-fit job: the phenotype that best explains the
silhouettes of the first seconds of a show (or of a short walk-in), the posture estimated
alongside.

Each round runs the estimator (estimator/pipeline.py) with the current body over the
first `seconds` of the footage, keeps posture frames apart in time (`FrameKeeper`), and
fits the phenotype to them with those postures held (estimator/body_fit.py). The next
round re-estimates the postures with the fitted body (its dictionary's hip heights and
joints put on the new rig: `estimator.dictionary.for_body`) and fits again from there.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from estimator.body import Body, Phenotype, PhenotypeModel
from estimator.body_fit import SLIDERS, BodyFitResult, FitFrame, fit_phenotype
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary, for_body
from estimator.frames import FrameSet
from estimator.pipeline import Pipeline
from estimator.posture.fit import PostureFitter
from estimator.posture.scoring import FrameScorer, PostureFit

log = logging.getLogger(__name__)


class FrameKeeper:
    """A posture step that fits as the show's fitter does and keeps, from `skip_s` on,
    the scorer and fit of posture frames at least `spacing_s` apart (`frames`)."""

    def __init__(self, config: EstimatorConfig, skip_s: float, spacing_s: float) -> None:
        self.inner = PostureFitter(config)
        self.skip_s = skip_s
        self.spacing_s = spacing_s
        self.frames: list[FitFrame] = []
        self._last_kept: float | None = None

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, scorer: FrameScorer, previous: PostureFit | None, now: float) -> PostureFit:
        fit = self.inner.estimate(scorer, previous, now)
        if now >= self.skip_s and (self._last_kept is None or now - self._last_kept >= self.spacing_s - 1e-9):
            self.frames.append(FitFrame(scorer, fit))
            self._last_kept = now
        return fit


def observed_frames(
    body: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: dict[str, list],
    frame_sets: Iterator[FrameSet],
    seconds: float,
    skip_s: float = 0.5,
    spacing_s: float = 0.1,
) -> list[FitFrame]:
    """The kept posture frames of the estimator run with `body` over the first `seconds`."""
    keeper = FrameKeeper(config, skip_s, spacing_s)
    pipe = Pipeline(body, dictionary, cameras, config, backgrounds, fitter=keeper)
    for fs in frame_sets:
        if fs.t > seconds:
            break
        pipe.update(fs)
    return keeper.frames


@dataclass(frozen=True)
class BodyFit:
    """The fitted body, the last round's result (its `start_score` is the start body's, on
    the last round's frames and postures, beside the fitted body's) and every round's
    phenotype."""

    body: Body
    result: BodyFitResult
    rounds: tuple[Phenotype, ...]

    def summary(self) -> dict[str, object]:
        return self.result.summary() | {
            "rounds": len(self.rounds),
            "hb_m": round(self.body.hb, 4),
            "height_m": round(float(self.body.full.vertices[:, 1].max()), 4),
        }


def fit_body(
    model: PhenotypeModel,
    start: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: dict[str, list],
    open_frames: Callable[[], Iterator[FrameSet]],
    seconds: float = 3.0,
    rounds: int = 2,
    sliders: Sequence[str] = SLIDERS,
    progress: Callable[[float], None] | None = None,
) -> BodyFit:
    """Alternate the posture (the estimator over the first `seconds`) and the phenotype,
    `rounds` times, from `start` (module docstring).

    Args:
        dictionary: built for `start`'s rig.
        open_frames: a fresh iterator over the footage's frame sets, from frame 0.
        sliders: the phenotype sliders fitted; the others keep `start`'s values (what the
            crew knows, e.g. her gender and age, need not be guessed from silhouettes).
        progress: called with the fraction done.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    unknown = [x for x in sliders if x not in SLIDERS]
    if unknown or not sliders:
        raise ValueError(f"sliders {list(sliders)}: choose one or more of {', '.join(SLIDERS)}")
    body, d = start, dictionary
    match_faces = start.match.num_faces
    phenotypes: list[Phenotype] = []
    result: BodyFitResult | None = None
    for r in range(rounds):
        frames = observed_frames(body, d, cameras, config, backgrounds, open_frames(), seconds)
        if not frames:
            raise ValueError(
                f"nobody was tracked in the first {seconds:g} s of the footage: the body fit needs her on the "
                "stage from the start (a walk-in); give more --seconds or footage that begins with her"
            )
        log.info("body fit round %d: %d posture frames", r + 1, len(frames))
        target = frames[0].scorer.index.match_mesh

        def report(x: float, r: int = r) -> None:
            if progress is not None:
                progress((r + x) / rounds)

        result = fit_phenotype(
            model, body, target, frames, body.phenotype, sliders, baseline=start.phenotype, progress=report
        )
        phenotypes.append(result.phenotype)
        fitted = model.body(result.phenotype, match_faces)
        d = for_body(d, fitted.skeleton, fitted.hb / body.hb)
        body = fitted
    assert result is not None
    return BodyFit(body, result, tuple(phenotypes))
