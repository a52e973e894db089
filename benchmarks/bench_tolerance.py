"""Benchmark: fit the adaptive tolerance on 1.5 M box-horizon pairs (target: at most 60 s).

Pairs are drawn from a known model (errors whose 90 % quantile is x . beta), so the table also shows
how close the recovered coefficients are. Run: ``.venv/bin/python benchmarks/bench_tolerance.py``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from beyondsight.permanence.tolerance_fit import Pairs, fit_tolerance_pairs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=1_500_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.pairs
    truth = {
        "vehicle": (0.0568, 0.1962, 0.2133),
        "cyclist": (0.1023, 0.1861, 0.2266),
        "pedestrian": (0.2641, 0.1457, 0.1774),
    }
    groups = rng.choice(list(truth), size=n, p=[0.7, 0.05, 0.25])
    t = rng.uniform(0.5, 6.0, n)
    v = rng.exponential(4.0, n)
    a = rng.exponential(0.6, n)
    beta = np.array([truth[g] for g in groups])
    q = beta[:, 0] * t + beta[:, 1] * v * t + beta[:, 2] * a * t**2
    pairs = Pairs(t, v, a, groups.astype(object), q * rng.uniform(0.0, 1.0 / 0.9, n))
    t0 = time.perf_counter()
    res = fit_tolerance_pairs(pairs)
    dt = time.perf_counter() - t0
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("| pairs | fit (s) | group | alpha | beta | gamma | truth | share above |")
    print("|---:|---:|---|---:|---:|---:|---|---:|")
    for g, tr in truth.items():
        c = res["coefficients"][g]
        print(f"| {n} | {dt:.1f} | {g} | {c['alpha']:.4f} | {c['beta']:.4f} | {c['gamma']:.4f} | "
              f"{tr[0]} / {tr[1]} / {tr[2]} | {res['fraction_above'][g]:.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
