"""Statistics figures: reconstruction error growth with the fitted tolerance, occlusion statistics,
and how long each model keeps the hidden actors it saw (retention).

The paper's supplementary figure of occlusion statistics (distribution of full-occlusion durations,
and of the ego distance of unobservable actors) and the (commented-out) "extrapolation error growth
with quantile fit" figure.
"""

from __future__ import annotations

import json
import os
from collections.abc import Collection
from pathlib import Path

import numpy as np

from ..core.geometry import NDArrayFloat
from ..core.io import save_figure_atomic


def _save(fig, out: str | os.PathLike[str]) -> Path:
    return save_figure_atomic(fig, out)


def error_growth(t: NDArrayFloat, v: NDArrayFloat, a: NDArrayFloat, group: np.ndarray, error: NDArrayFloat,
                 result: dict, out: str | os.PathLike[str]) -> Path:  # fmt: skip
    """Error against horizon per group: pairs, binned mean and P90, and the fitted 90 % tolerance
    (each pair's own ``alpha t + beta v t + gamma a t^2``, averaged per horizon)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [g for g in ("vehicle", "cyclist", "pedestrian") if (group == g).any()] or ["vehicle"]
    fig, axes = plt.subplots(1, len(groups), figsize=(4.6 * len(groups), 3.8), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, g in zip(axes[0], groups, strict=True):
        m = group == g
        tt, ee = t[m], error[m]
        if m.sum() > 4000:
            sub = rng.choice(m.sum(), 4000, replace=False)
            ax.scatter(tt[sub], ee[sub], s=2, alpha=0.25, color="#7f7f7f", label="pairs (sample)")
        elif m.any():
            ax.scatter(tt, ee, s=2, alpha=0.25, color="#7f7f7f", label="pairs")
        steps = np.unique(np.round(tt * 2) / 2) if m.any() else np.zeros(0)
        if len(steps):
            p90 = [np.quantile(ee[np.isclose(tt, s)], 0.9) for s in steps]
            mean = [ee[np.isclose(tt, s)].mean() for s in steps]
            ax.plot(steps, p90, "o-", color="#d62728", ms=3, label="P90 per horizon")
            ax.plot(steps, mean, "s-", color="#1f77b4", ms=3, label="mean per horizon")
        c = result["coefficients"][g]
        tol = c["alpha"] * tt + c["beta"] * v[m] * tt + c["gamma"] * a[m] * tt**2
        if len(steps):
            mean_tol = [tol[np.isclose(tt, s)].mean() for s in steps]
            ax.plot(steps, mean_tol, "--", color="k", label="fitted 90% tolerance (mean over pairs)")
        ax.set_title(f"{g}: a={c['alpha']:.3f} b={c['beta']:.3f} g={c['gamma']:.3f}", fontsize=9)
        ax.set_xlabel("horizon t (s)")
        ax.set_ylabel("centre error (m)")
        ax.set_ylim(0, max(1.0, float(np.quantile(ee, 0.98)) * 1.3) if m.any() else 1.0)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    return _save(fig, out)


def occlusion_stats(dataroot: str | os.PathLike[str], version: str, out: str | os.PathLike[str]) -> Path:
    """Full-occlusion durations and ego distances of unobservable boxes of a permanence version."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(dataroot) / version
    anns = json.loads((folder / "sample_annotation.json").read_text())
    sds = json.loads((folder / "sample_data.json").read_text())
    poses = {p["token"]: p for p in json.loads((folder / "ego_pose.json").read_text())}
    ego_of = {
        sd["sample_token"]: poses[sd["ego_pose_token"]]["translation"] for sd in sds if sd["is_key_frame"]
    }
    by_token = {a["token"]: a for a in anns}
    durations, dists = [], []
    for a in anns:
        if a["observable"]:
            continue
        e = ego_of.get(a["sample_token"])
        if e is not None:
            dists.append(float(np.hypot(a["translation"][0] - e[0], a["translation"][1] - e[1])))
        nxt = by_token.get(a["next"]) if a["next"] else None
        if nxt is None or nxt["observable"]:  # the last state of an unobservable run
            durations.append(a["unobs_duration"] + 0.5)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    axes[0].hist(durations, bins=np.arange(0, 21, 0.5), color="#9467bd")
    axes[0].set_xlabel("full-occlusion duration (s)")
    axes[0].set_ylabel("occlusion intervals")
    axes[1].hist(dists, bins=np.arange(0, 81, 2.5), color="#ff7f0e")
    axes[1].set_xlabel("ego distance of unobservable boxes (m)")
    axes[1].set_ylabel("boxes")
    fig.suptitle(
        f"{version}: {len(durations)} occlusion intervals, {len(dists)} unobservable boxes", fontsize=9
    )
    fig.tight_layout()
    return _save(fig, out)


def retention_curves(curves: dict[str, dict], labels: dict[str, str], out: str | os.PathLike[str],
                     main: Collection[str] = ()) -> Path:  # fmt: skip
    """Per model, against time since the actor was last observed: the share of hidden actors seen at
    their last sight that still have a prediction within 2 m, and the median score kept
    (`eval.persistence_bound.retention`). The ``main`` models are drawn solid, the others dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, c in curves.items():
        style = "-" if name in main else ":"
        axes[0].plot(c["t"], c["kept"], style, marker="o", ms=3, label=labels.get(name, name))
        axes[1].plot(c["t"], c["score_ratio"], style, marker="o", ms=3, label=labels.get(name, name))
    axes[0].set_ylabel("kept (prediction within 2 m, any score)")
    axes[1].set_ylabel("median score now / at last sight")
    for ax in axes:
        ax.set_xlabel("time since last observed (s; last point: and longer)")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out)
