"""Python's cycle collector kept off the large acyclic structures that results files are.

Why: a results file of 160,000 boxes with forecasts is about 30 million lists and dicts. CPython's
cyclic collector visits every tracked container in each full collection, and runs one whenever
the long-lived containers grow by a quarter, so building or reading such a structure keeps
re-scanning what was built before it. None of it can form a cycle (JSON data, records of floats),
and reference counting frees it as usual; scanning it only costs time. Measured on a 2-core AMD
EPYC under load (benchmarks/README.md, "Scoring cost"): reading a 372 MB results file 40.5 s ->
25.3 s, and the conversion of a sample of 300 boxes to records 46.0 -> 15.8 ms once the samples
before it are frozen. The devkit's loading of the `--preset large` tables (344,000 annotations,
`nuscenes.reader.load_nuscenes`) took 56.0-57.5 s with it and 42.8-44.1 s without, under the same
load (two runs each, alternated).
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def no_cycle_collection() -> Iterator[None]:
    """Pause the cyclic collector for a block that builds only acyclic data (e.g. ``json.load``);
    it is enabled again after the block if it was before."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@contextmanager
def freezing() -> Iterator[Callable[[], None]]:
    """For a block that grows a long-lived structure piece by piece: yields ``gc.freeze``, to call
    after each piece, so later collections skip what is already built; afterwards everything
    frozen returns to the collector (``gc.unfreeze``), as the oldest generation."""
    try:
        yield gc.freeze
    finally:
        gc.unfreeze()
