"""`core.gc_pause`: the cycle collector paused or frozen for a block, and restored after it."""

from __future__ import annotations

import gc

import pytest

from beyondsight.core.gc_pause import freezing, no_cycle_collection


def test_the_collector_is_off_inside_and_back_as_it_was_after_even_on_error() -> None:
    assert gc.isenabled()
    with no_cycle_collection():
        assert not gc.isenabled()
    assert gc.isenabled()
    with pytest.raises(RuntimeError), no_cycle_collection():
        raise RuntimeError("boom")
    assert gc.isenabled()
    gc.disable()
    try:
        with no_cycle_collection():
            pass
        assert not gc.isenabled()  # it was off before: it stays off
    finally:
        gc.enable()


def test_what_a_block_froze_returns_to_the_collector() -> None:
    kept = [[i] for i in range(1000)]
    with freezing() as freeze:
        freeze()
        assert gc.get_freeze_count() >= len(kept)
    assert gc.get_freeze_count() == 0
