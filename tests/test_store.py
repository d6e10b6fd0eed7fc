"""The console database: shows, motion, camera sets, assets; recovery after a crash."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.console.store import Store


def test_shows_and_motion_round_trip(tmp_path: Path) -> None:
    s = Store(tmp_path / "db.sqlite")
    sid = s.create_show("rehearsal", {"body": "b"})
    s.update_show(sid, state="running", started_at=1.0)
    s.append_motion(sid, [{"frame": f, "t": f / 100, "x": [f]} for f in range(5)])
    s.append_motion(sid, [{"frame": 5, "t": 0.05, "x": [5]}])
    show = s.show(sid)
    assert show is not None and show["state"] == "running" and show["frames"] == 6
    assert [r["frame"] for r in s.motion(sid)] == list(range(6))
    with pytest.raises(ValueError, match="unknown show fields"):
        s.update_show(sid, colour="red")
    s.close()
    # A server killed while the show ran: on restart the show reads as interrupted, motion kept.
    s2 = Store(tmp_path / "db.sqlite")
    show = s2.show(sid)
    assert show is not None and show["state"] == "interrupted" and show["frames"] == 6


def test_camera_sets_and_assets(tmp_path: Path) -> None:
    s = Store(tmp_path / "db.sqlite")
    s.put_camera_set("stage", {"cameras": []})
    assert s.camera_sets() == ["stage"] and s.camera_set("stage") == {"cameras": []}
    s.put_asset("body", "anna", tmp_path / "anna.npz", {"height": 1.7})
    assert s.asset("body", "anna")["meta"] == {"height": 1.7}  # type: ignore[index]
    assert s.asset("dictionary", "anna") is None
    with pytest.raises(ValueError, match="asset kind"):
        s.put_asset("costume", "x", tmp_path)
