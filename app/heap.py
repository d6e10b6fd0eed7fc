"""Keeping Python's garbage collector off a live show's frame sets.

A process that holds the web server, numba, SciPy, the body, the dictionary and its search
index tracks many objects, and a full (oldest-generation) collection walks all of them with
the GIL held, stalling every thread: the frame set behind it is late by the whole walk,
which makes the show's worst latencies. Nearly all of those objects live as long as the
show, so once it is set up they are moved out of the collector's reach (`gc.freeze`); a
full collection then walks only what was made since. Objects stay freed by their reference
counts as usual; only cycles among the frozen ones wait until the heap is thawed.

`bench/show_stalls.py` measures the stalls with the heap frozen and without.
"""

from __future__ import annotations

import gc
import threading

_lock = threading.Lock()
_holders = 0


def freeze_long_lived() -> None:
    """Freeze every object the process tracks now. Shows that overlap share one freeze: the
    heap is thawed when the last of them calls `thaw_long_lived`. No collection first: one
    would walk the whole heap on the show's start, and what is garbage already is collected
    after the thaw."""
    global _holders
    with _lock:
        if _holders == 0:
            gc.freeze()
        _holders += 1


def thaw_long_lived() -> None:
    """Undo one `freeze_long_lived`; the last one gives the frozen objects back to the
    collector (what became garbage meanwhile is collected at its next full pass)."""
    global _holders
    with _lock:
        if _holders == 0:
            raise RuntimeError("thaw_long_lived without freeze_long_lived")
        _holders -= 1
        if _holders == 0:
            gc.unfreeze()
