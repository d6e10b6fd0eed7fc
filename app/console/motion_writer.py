"""The show's motion written to the store from a thread of its own.

A batch of estimate records costs the store its JSON, its compression and a SQLite
transaction, and now and then a WAL checkpoint that waits on the disk. On the show thread
that time would delay the frame sets behind it; here the show thread only hands the batch
over. The batches are written in the order they were handed over, each as soon as the
one before it is, so what a crash can lose stays what the show had not yet handed over.
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Protocol


class MotionStore(Protocol):
    def append_motion(self, show_id: int, records: list[dict[str, Any]]) -> None: ...


class MotionWriter:
    """Writes batches of one show's records with `store.append_motion`, in order.

    `submit` raises the error a batch before met (the disk full, the database gone), so
    that the show stops at its next batch as it would have where it wrote itself; after an
    error nothing more is written. `close` writes what is queued and ends the thread."""

    def __init__(self, store: MotionStore, show_id: int) -> None:
        self.store, self.show_id = store, show_id
        self.error: Exception | None = None
        self._batches: queue.Queue[list[dict[str, Any]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._write, name=f"show-{show_id}-motion", daemon=True)
        self._thread.start()

    def submit(self, records: list[dict[str, Any]]) -> None:
        """Queue a batch (the caller hands it over and does not change it)."""
        if self.error is not None:
            raise self.error
        if records:
            self._batches.put(records)

    def close(self) -> Exception | None:
        """Write every queued batch, end the thread; returns the error met, if any."""
        self._batches.put(None)
        self._thread.join()
        return self.error

    def _write(self) -> None:
        while (batch := self._batches.get()) is not None:
            if self.error is None:
                try:
                    self.store.append_motion(self.show_id, batch)
                except Exception as exc:  # handed to the show thread at its next batch
                    self.error = exc
