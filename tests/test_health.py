"""app/console/health.py: figures kept once a second, alarms raised after their hold time
with a line that says what to do, cleared when the figures recover, and logged."""

from __future__ import annotations

from typing import Any

from app.console.health import HOLD_S, HealthMonitor


def status(cam1_fps: float, dropped: int = 0, send_ms: float = 20.0, score: float = 0.8) -> dict[str, Any]:
    cams = [
        {"name": "cam0", "fps": 100.0, "dropped": 0, "late": 0, "score": score},
        {"name": "cam1", "fps": cam1_fps, "dropped": dropped, "late": 0, "score": score},
    ]
    return {"fps": 95.0, "capture_to_send_ms": {"p50": send_ms, "p99": send_ms * 2}, "cameras": cams}


def test_a_slow_camera_raises_a_red_alarm_after_its_hold_and_clears() -> None:
    m = HealthMonitor({"cam0": 100.0, "cam1": 100.0})
    m.sample(status(100.0), 0.0)
    m.sample(status(60.0), 1.0)
    assert m.alarms == []  # one slow second raises nothing
    m.sample(status(60.0), 1.0 + HOLD_S)
    (alarm,) = m.alarms
    assert alarm.level == "red" and alarm.camera == "cam1" and alarm.panel == "rate"
    assert alarm.message.startswith("cam1 delivers 60 of 100 fps: check its cable")
    m.sample(status(85.0), 2.0 + HOLD_S)  # better, still low: amber at once (the rule held on)
    assert [a.level for a in m.alarms] == ["amber"]
    m.sample(status(100.0), 3.0 + HOLD_S)
    assert m.alarms == []
    assert [(e["event"], e["level"]) for e in m.log] == [("raised", "red"), ("raised", "amber"), ("cleared", "amber")]
    assert len(m.history) == 5 and m.history[-1]["cameras"]["cam1"]["fps"] == 100.0


def test_drops_latency_and_score_each_say_what_to_do() -> None:
    m = HealthMonitor({"cam0": 100.0, "cam1": 100.0})
    for t in range(4):
        m.sample(status(100.0, dropped=30 * t, send_ms=300.0, score=0.3), float(t))
    by_key = {a.key: a for a in m.alarms}
    assert by_key["drops:cam1"].level == "red" and "30 frames a second dropped" in by_key["drops:cam1"].message
    assert by_key["latency"].level == "red" and "300 ms" in by_key["latency"].message
    assert by_key["score"].level == "amber" and "calibration" in by_key["score"].message
    assert m.history[-1]["cameras"]["cam1"]["dropped_per_s"] == 30.0
