"""app/heap.py: the heap frozen while any show runs, thawed when the last one stops."""

from __future__ import annotations

import gc

import pytest

from app.heap import freeze_long_lived, thaw_long_lived


def test_overlapping_shows_share_one_freeze_and_the_last_thaws_it() -> None:
    assert gc.get_freeze_count() == 0
    freeze_long_lived()
    frozen = gc.get_freeze_count()
    assert frozen > 0
    freeze_long_lived()  # a second show: nothing more to freeze, one more holder
    thaw_long_lived()
    assert gc.get_freeze_count() >= frozen  # the first show still runs
    thaw_long_lived()
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError, match="without freeze_long_lived"):
        thaw_long_lived()
