"""The small HTML pieces of the demo report: number formatting, a titled table, nested look-ups."""

from __future__ import annotations

import html
from typing import Any

import numpy as np


def fmt(v: float | None, digits: int = 3) -> str:
    """``v`` with ``digits`` decimals; a dash for None or a non-finite float."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def pct(v: float | None) -> str:
    """A share as a percentage with two decimals; a dash for None."""
    return "–" if v is None else fmt(100.0 * v, 2)


def table(title: str, header: list[str], rows: list[list[str]], note: str = "") -> str:
    """An ``<h2>`` title, the table (every cell escaped) and an optional note below it."""
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    n = f"<p class='note'>{html.escape(note)}</p>" if note else ""
    return f"<h2>{html.escape(title)}</h2><table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>{n}"


def get(d: dict, *keys: str, default: Any = None) -> Any:
    """``d[k0][k1]...``, or ``default`` where a level is missing or not a dict."""
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d
