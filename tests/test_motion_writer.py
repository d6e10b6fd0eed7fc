"""The show's motion writer (app/console/motion_writer.py): batches stored in order, all of
them by `close`, and a store error handed to the show thread at its next batch."""

from __future__ import annotations

import threading
from typing import Any

import pytest

from app.console.motion_writer import MotionWriter
from app.console.store import Store


class FailingStore:
    """Stores batches until the `fail_at`-th, which raises as a full disk would."""

    def __init__(self, fail_at: int) -> None:
        self.fail_at, self.batches = fail_at, []
        self.failed = threading.Event()

    def append_motion(self, show_id: int, records: list[dict[str, Any]]) -> None:
        if len(self.batches) == self.fail_at:
            self.failed.set()
            raise OSError("database or disk is full")
        self.batches.append((show_id, records))


def test_batches_are_stored_in_order_and_all_of_them_by_close(tmp_path) -> None:
    store = Store(tmp_path / "vfs.sqlite")
    show = store.create_show("s", {})
    writer = MotionWriter(store, show)
    for k in range(50):
        writer.submit([{"frame": 3 * k + i, "t": (3 * k + i) / 100} for i in range(3)])
    writer.submit([])  # nothing to store, nothing queued
    assert writer.close() is None
    assert [r["frame"] for r in store.motion(show)] == list(range(150))


def test_an_error_reaches_the_next_submit_and_nothing_after_it_is_written() -> None:
    store = FailingStore(fail_at=2)
    writer = MotionWriter(store, 7)
    for k in range(3):
        writer.submit([{"frame": k}])
    assert store.failed.wait(5.0)
    with pytest.raises(OSError, match="disk is full"):
        for _ in range(100):  # the writer records the error just after raising it
            writer.submit([{"frame": 99}])
            threading.Event().wait(0.01)
    assert isinstance(writer.close(), OSError)
    assert [r for _, b in store.batches for r in b] == [{"frame": 0}, {"frame": 1}]
