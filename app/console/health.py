"""A running show's health over time, and the alarms that tell the crew what is wrong.

`HealthMonitor.sample` takes the show's status once a second (ShowRunner's watcher thread):
it keeps the last minutes of figures for the dashboard's plots (the pipeline's rate,
capture -> send, per camera its delivered rate, drops and late frames a second, the
silhouette score) and turns the figures into alarms by the rules of `alarms_for`, each a
line that says what is wrong and what to do. An alarm is raised when its rule has held for
`HOLD_S` seconds (a show's first second, or one slow frame, raises nothing) and cleared when
it no longer holds; raising and clearing are logged with their times, and the log is stored
with the show.
"""

from __future__ import annotations

import collections
from dataclasses import asdict, dataclass
from typing import Any, Literal

#: A camera delivering less than this share of its rate is amber, below the second red.
CAMERA_RATE_AMBER, CAMERA_RATE_RED = 0.9, 0.7
#: Frames a second a camera's queue drops (the show does not take them in time).
DROPS_AMBER, DROPS_RED = 5.0, 20.0
#: Capture -> websocket send, median, milliseconds.
SEND_MS_AMBER, SEND_MS_RED = 100.0, 250.0
#: The share of the cameras' frame sets the show estimates.
ESTIMATED_AMBER = 0.5
#: Mean silhouette score per camera (0..1): below it the model and the images disagree.
SCORE_AMBER = 0.5
#: Seconds a rule must hold before its alarm is raised.
HOLD_S = 2.0
#: Seconds of figures kept for the plots.
KEEP_S = 300


@dataclass(frozen=True)
class Alarm:
    """level: amber (look at it) or red (act now); panel: the plot it belongs to (rate,
    latency, drops, score); camera: the camera it is about, if one."""

    key: str
    level: Literal["amber", "red"]
    panel: Literal["rate", "latency", "drops", "score"]
    camera: str | None
    message: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _level(value: float, amber: float, red: float, below: bool) -> Literal["amber", "red"] | None:
    if (value < red) if below else (value > red):
        return "red"
    if (value < amber) if below else (value > amber):
        return "amber"
    return None


def alarms_for(sample: dict[str, Any], camera_fps: dict[str, float]) -> list[Alarm]:
    """The alarms one sample's figures call for (without the hold time). `sample` as
    `HealthMonitor` keeps them; `camera_fps`: each camera's nominal rate."""
    out: list[Alarm] = []
    for name, cam in sample["cameras"].items():
        nominal = camera_fps.get(name, 0.0)
        if nominal > 0 and cam["fps"] is not None:
            level = _level(cam["fps"] / nominal, CAMERA_RATE_AMBER, CAMERA_RATE_RED, below=True)
            if level:
                out.append(
                    Alarm(
                        f"rate:{name}",
                        level,
                        "rate",
                        name,
                        f"{name} delivers {cam['fps']:.0f} of {nominal:.0f} fps: check its cable, its exposure "
                        "(a long exposure lowers the rate) or the network to it",
                    )
                )
        level = _level(cam["dropped_per_s"], DROPS_AMBER, DROPS_RED, below=False)
        if level:
            out.append(
                Alarm(
                    f"drops:{name}",
                    level,
                    "drops",
                    name,
                    f"{name}: {cam['dropped_per_s']:.0f} frames a second dropped before the show took them: it falls "
                    "behind; lower the posture rate (profile or max_posture_every) or run fewer cameras",
                )
            )
    send = sample.get("send_p50_ms")
    if send is not None:
        level = _level(send, SEND_MS_AMBER, SEND_MS_RED, below=False)
        if level:
            out.append(
                Alarm(
                    "latency",
                    level,
                    "latency",
                    None,
                    f"capture to send takes {send:.0f} ms (median): the renderer lags the stage; lower the posture "
                    "rate, or look for another program using the cores",
                )
            )
    nominal = min(camera_fps.values()) if camera_fps else 0.0
    if nominal > 0 and sample["fps"] < ESTIMATED_AMBER * nominal:
        out.append(
            Alarm(
                "estimated",
                "amber",
                "rate",
                None,
                f"the show estimates {sample['fps']:.0f} of {nominal:.0f} frame sets a second: it skips the rest; "
                "lower the posture rate or run fewer cameras",
            )
        )
    score = sample.get("score")
    if score is not None and score < SCORE_AMBER:
        out.append(
            Alarm(
                "score",
                "amber",
                "score",
                None,
                f"the silhouettes match the model poorly (score {score:.2f} per camera): check the empty-stage "
                "background (lights changed?), the calibration (a camera moved?) and the body",
            )
        )
    return out


class HealthMonitor:
    """The last `KEEP_S` seconds of a show's figures, its alarms and their log."""

    def __init__(self, camera_fps: dict[str, float]) -> None:
        self.camera_fps = dict(camera_fps)
        self.history: collections.deque[dict[str, Any]] = collections.deque(maxlen=KEEP_S)
        self.alarms: list[Alarm] = []
        self.log: list[dict[str, Any]] = []
        self._since: dict[str, float] = {}  # rule key -> when it began to hold
        self._last: dict[str, tuple[float, int, int]] = {}  # camera -> (t, dropped, late)

    def sample(self, status: dict[str, Any], now: float) -> dict[str, Any]:
        """Take one status (ShowRunner.status) at time `now` (seconds): keep its figures,
        raise and clear alarms. Returns the sample kept."""
        cams: dict[str, dict[str, Any]] = {}
        scores = []
        for c in status["cameras"]:
            t0, dropped0, late0 = self._last.get(c["name"], (now, c["dropped"], c["late"]))
            dt = max(now - t0, 1e-6)
            cams[c["name"]] = {
                "fps": c["fps"],
                "dropped_per_s": (c["dropped"] - dropped0) / dt if now > t0 else 0.0,
                "late_per_s": (c["late"] - late0) / dt if now > t0 else 0.0,
            }
            self._last[c["name"]] = (now, c["dropped"], c["late"])
            if c.get("score") is not None:
                scores.append(float(c["score"]))
        kept = {
            "t": round(now, 3),
            "fps": status["fps"],
            "send_p50_ms": status["capture_to_send_ms"].get("p50"),
            "score": round(sum(scores) / len(scores), 4) if scores else None,
            "cameras": cams,
        }
        self.history.append(kept)
        holding = {a.key: a for a in alarms_for(kept, self.camera_fps)}
        for key in list(self._since):
            if key not in holding:
                del self._since[key]
        for key in holding:
            self._since.setdefault(key, now)
        raised = {k: a for k, a in holding.items() if now - self._since[k] >= HOLD_S}
        before = {a.key: a for a in self.alarms}
        for key, alarm in raised.items():
            if key not in before or before[key].level != alarm.level:
                self.log.append({"t": round(now, 3), "event": "raised"} | alarm.to_dict())
        for key, alarm in before.items():
            if key not in raised:
                self.log.append({"t": round(now, 3), "event": "cleared"} | alarm.to_dict())
        self.alarms = list(raised.values())
        return kept
