"""A live show's estimator on a Ray cluster (`vfs serve --cluster`): what the show loop
(app/console/show.py) runs in place of `app.schedule.planned_pipeline`.

The console keeps its capture threads, the frame-set assembler, the latency rule, the camera
health and the overlays as on one machine. For recorded videos each camera worker reads its
own camera's frames (the console sends the frame numbers); for live cameras the console
sends each frame set's images over the data channel (app/cluster/channels.py). The workers
observe, the fitter fits, the estimates come back in order. The show loop sets the posture
interval on `run.pipeline` as it does on one machine, and each frame set is sent with the
interval in force.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from app.cluster.runner import ClusterPipeline, FrameRequest, connect
from estimator.body import Body
from estimator.camera import CameraSet
from estimator.config import EstimatorConfig
from estimator.dictionary import PostureDictionary
from estimator.frames import Estimate, FrameSet
from estimator.posture.index import SearchIndex

#: Frame sets in flight when the show does not say (its latency rule usually does).
DEFAULT_AHEAD = 3


class PostureInterval:
    """Stands where the show loop finds `run.pipeline`: the posture interval it sets, and
    `reset` for a new performance."""

    def __init__(self, cluster: ClusterPipeline, posture_every: int) -> None:
        self.cluster = cluster
        self.posture_every = posture_every

    def reset(self) -> None:
        self.cluster.reset()


class ClusterRun:
    """The cluster as the show loop drives it: `estimates(frame_sets, ahead)` like
    `PlannedPipeline.estimates`. A frame set the fitter died with yields no estimate;
    `restarts` lists the frames where the fitter began again with a re-initialisation."""

    def __init__(self, cluster: ClusterPipeline, posture_every: int, send_images: bool = True) -> None:
        self.cluster = cluster
        self.send_images = send_images
        self.pipeline = PostureInterval(cluster, posture_every)
        self.restarts: list[int] = []
        self.lost: list[int] = []

    @property
    def restarting(self) -> set[str]:
        """Cameras whose result did not reach the last fit (their workers restarting)."""
        return self.cluster.restarting

    def estimates(
        self, frame_sets: Iterable[FrameSet], ahead: int | Callable[[], int] | None = None
    ) -> Iterator[Estimate]:
        """The estimates of `frame_sets`, in order, after a reset (a new performance)."""
        self.cluster.reset()
        send = self.send_images
        requests = (FrameRequest(fs.frame, fs.t, 0.0, fs.images if send else None) for fs in frame_sets)
        if ahead is None:
            window: int | Callable[[], int] = DEFAULT_AHEAD + 1
        elif callable(ahead):
            window = lambda: ahead() + 1  # noqa: E731 (the frame being fitted, and those observed ahead)
        else:
            window = ahead + 1
        for got in self.cluster.estimates(requests, window, lambda: self.pipeline.posture_every):
            if got.fitter_restarted:
                self.restarts.append(got.frame)
            if got.estimate is None:
                self.lost.append(got.frame)
                continue
            yield got.estimate


@contextmanager
def cluster_run(
    address: str,
    body: Body,
    dictionary: PostureDictionary,
    cameras: CameraSet,
    config: EstimatorConfig,
    backgrounds: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    index: SearchIndex | None = None,
    footage: Mapping[str, Path] | None = None,
) -> Iterator[ClusterRun]:
    """The show's actors on the Ray cluster at `address` ("auto": a local one), stopped on
    leaving the block (the cluster itself stays for the next show). `footage`: camera name
    -> the recorded video its worker reads (None: the images are sent)."""
    connect(address)
    with ClusterPipeline(body, dictionary, cameras, config, backgrounds, footage, index) as cluster:
        yield ClusterRun(cluster, config.posture_every, send_images=footage is None)
