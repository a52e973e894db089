"""The demo's report: the paper's tables with our numbers, and the figures, as one HTML page.

The tables are `report_tables`; the figures are PNGs beside the page (`qualitative` draws the BEV
frames where the baseline drops an occluded actor and BeyondSight keeps it; retention of hidden
actors, occlusion statistics and error growth come from `stats`, the scene from `scene`). This
module assembles the page.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Final

from ..core.io import write_text_atomic
from .qualitative import qualitative
from .report_tables import (
    NAMES,
    PAPER,
    ablation_table,
    annotation_stats_table,
    bound_table,
    coefficients_table,
    label_quality_table,
    observability_tables,
    occlusion_table,
    perception_table,
    planning_table,
    spread_table,
    summary_section,
)

__all__ = ["NAMES", "PAPER", "qualitative", "write_report"]

#: the page's style sheet.
STYLE: Final[str] = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}table{border-collapse:collapse;margin:.5em 0}"
    "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
    "th{background:#f0f0f0}.note{color:#666;font-size:90%}img{max-width:100%}h2{margin-top:1.5em}"
)
#: the figures under ``WORK/figures`` shown at the end of the page, with their captions (the
#: qualitative figure's caption depends on what it found).
FIGURES: Final[tuple[tuple[str, str], ...]] = (
    ("scene.png", "A validation scene of nuScenes-Permanence (boxes by provenance)"),
    ("retention.png", "Does each model keep the hidden actors it saw? Left: share of hidden GT boxes "
     "whose actor the model detected at its last sight that still have a same-class prediction within 2 m; "
     "right: median of the best such score over the score at the last sight"),
    ("occlusion_stats.png", "Occlusion statistics"),
    ("error_growth.png", "Reconstruction error growth with the fitted 90 % tolerance"),
)  # fmt: skip


def _figures(figs: Path, qual: tuple[Path, bool] | None) -> str:
    """The ``<figure>`` elements of the figures that exist (the qualitative one first, when drawn)."""
    qual_caption = (
        "An occluded actor: the baseline drops it, BeyondSight keeps it"
        if qual and qual[1]
        else "No validation sample where BeyondSight keeps an occluded actor that the baseline drops; the closest case"
    )
    img = []
    for name, caption in (("qualitative.png", qual_caption), *FIGURES):
        if (figs / name).exists() and (name != "qualitative.png" or qual):
            img.append(
                f"<figure><img src='figures/{name}'><figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    return "".join(img)


def write_report(work: Path, stats: dict, quality: dict, tol: dict, metrics: dict[str, dict], sources: dict[str, str],
                 timings: dict[str, float], gt: dict, bounds: dict[str, dict] | None = None,
                 references: dict[str, dict] | None = None, data_note: str = "",
                 spread: dict | None = None) -> Path:  # fmt: skip
    """Write ``WORK/report.html`` (atomically); figures are PNGs beside it. ``references``: planners
    that are no model (planning metrics only), as extra rows of the planning table; ``spread``: the
    scene bootstrap (`report_tables.spread_table`)."""
    figs = work / "figures"
    qual = qualitative(work, gt, figs / "qualitative.png")
    src = "".join(f"<li>{html.escape(NAMES.get(n, n))}: {html.escape(s)}</li>" for n, s in sources.items())
    tim = ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
    body = (
        "<h1>BeyondSight demo report</h1>"
        + summary_section(metrics, references, data_note or "the embedded simulator")
        + f"<p>Models: <ul>{src}</ul></p><p class='note'>Timings: {html.escape(tim)}</p>"
        + planning_table(metrics, references) + perception_table(metrics) + observability_tables(metrics)
        + (spread_table(spread) if spread else "")
        + ablation_table(metrics) + (bound_table(bounds) if bounds else "") + occlusion_table(metrics)
        + label_quality_table(quality) + coefficients_table(tol) + annotation_stats_table(stats)
        + _figures(figs, qual)
    )  # fmt: skip
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>BeyondSight report</title><style>{STYLE}</style></head><body>{body}</body></html>"
    return write_text_atomic(work / "report.html", page)
