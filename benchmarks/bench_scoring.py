"""Speed of what the demo does after `predict`, on a demo work dir: reading results files, the
scene bootstrap, and building records from decoded boxes (the Python-side half of `predict`).

Timed:
- ``json.load`` of one results file with Python's cycle collector running, against
  `core.io.read_json` (collector paused, `core.gc_pause`);
- `eval.bootstrap.scene_bootstrap` of ``--models`` with 2 and with ``--draws`` draws: the
  difference is the cost per draw, the rest reading and matching;
- `train.predict._to_global` on ``--samples`` synthetic samples of ``--boxes`` boxes (6-mode
  forecasts), every sample's records kept as `predict` keeps them, with the collector scanning
  them and with the samples before frozen (what `predict` does).

Usage: ``python benchmarks/bench_scoring.py --work W --gt GT [--models beyondsight baseline-standard]
[--draws 20] [--samples 400] [--boxes 300]``; W is a ``beyondsight demo --work-dir`` (its
``tolerance.json`` and ``<row>/results.json``), GT the val ground truth (``beyondsight export-gt``).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from beyondsight.core.io import read_json
from beyondsight.eval.bootstrap import _load, scene_bootstrap
from beyondsight.eval.tolerance_apply import normalize_tolerance
from beyondsight.train.predict import _to_global

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "train"))
from test_predict import _detections  # the unit test's synthetic decoded boxes


def _seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _conversion(samples: int, boxes: int, freeze: bool) -> float:
    frame = SimpleNamespace(ego_translation=[1.0, 2.0, 0.0], ego_rotation=[0.8, 0.0, 0.0, 0.6],
                            sample_token="t", scene="s")  # fmt: skip
    det = _detections(boxes)
    kept = []
    t0 = time.perf_counter()
    try:
        for _ in range(samples):
            kept.append(_to_global(frame, det))
            if freeze:
                gc.freeze()
    finally:
        gc.unfreeze()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--gt", type=Path, required=True)
    ap.add_argument("--models", nargs="+", default=["beyondsight", "baseline-standard"])
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--boxes", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(1)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    first = a.work / a.models[0] / "results.json"
    print(f"results file {first} ({first.stat().st_size / 1e6:.0f} MB):")
    with open(first, encoding="utf-8") as f:
        print(f"  json.load, collector on   {_seconds(lambda: json.load(f)):7.1f} s")
    print(f"  read_json, collector off  {_seconds(lambda: read_json(first)):7.1f} s")
    gt, tol = read_json(a.gt), read_json(a.work / "tolerance.json")
    res = {m: read_json(a.work / m / "results.json") for m in a.models}
    t0 = time.perf_counter()
    inputs = _load(gt, res, normalize_tolerance(tol), "any")
    t_load = time.perf_counter() - t0
    scene_of = np.asarray([gt["samples"][t]["scene"] for t in inputs.sample_tokens])
    scenes = list(dict.fromkeys(scene_of))
    rng = np.random.default_rng(0)
    orders = [np.concatenate([np.flatnonzero(scene_of == scenes[j]) for j in rng.integers(0, len(scenes), len(scenes))])
              for _ in range(a.draws)]  # fmt: skip
    t_draws = _seconds(lambda: [inputs.score(o) for o in orders])
    t_all = _seconds(lambda: scene_bootstrap(gt, res, tol, n=a.draws, ignore_rule="any"))
    print(f"bootstrap of {len(a.models)} models: reading and matching once {t_load:.1f} s, "
          f"{t_draws / a.draws / len(a.models):.3f} s per model and draw; "
          f"scene_bootstrap with {a.draws} draws {t_all:.1f} s")  # fmt: skip
    res.clear()  # the conversion below runs without them in memory
    for freeze in (False, True):
        t = _conversion(a.samples, a.boxes, freeze)
        print(f"records of {a.samples} samples x {a.boxes} boxes, {'frozen' if freeze else 'scanned'}: "
              f"{t:.1f} s ({1000 * t / a.samples:.1f} ms per sample)")  # fmt: skip


if __name__ == "__main__":
    main()
