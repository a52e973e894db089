"""Atomic writes: a temporary file in the target folder, then a rename, so readers (and a crash)
never see half a file."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any


def read_json(path: str | os.PathLike[str], what: str = "") -> Any:
    """The JSON content of ``path``; a missing, unreadable, truncated or hostile file (invalid JSON,
    nesting too deep, an integer too long to parse) is a one-line `BeyondSightError` naming it."""
    from .errors import BeyondSightError
    from .gc_pause import no_cycle_collection

    label = f"{what} {os.fspath(path)}" if what else os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f, no_cycle_collection():
            return json.load(f)
    except OSError as e:
        raise BeyondSightError(f"{label}: cannot read: {e.strerror or e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BeyondSightError(f"{label}: cannot read: not valid JSON ({' '.join(str(e).split())})") from None
    except RecursionError:
        raise BeyondSightError(f"{label}: cannot read: JSON nested too deeply") from None
    except ValueError as e:  # e.g. an integer longer than Python's digit limit
        detail = " ".join(str(e).split())[:120]
        raise BeyondSightError(f"{label}: cannot read: unreadable JSON value ({detail})") from None


def check_output_path(path: str | os.PathLike[str], what: str = "--out") -> Path:
    """``path`` as a `Path` if a file can be written there, else a one-line `BeyondSightError` naming
    it: checked before the work starts, so a bad ``--out`` fails in a second, not after the work."""
    from .errors import BeyondSightError

    p = Path(path)
    if p.is_dir():
        raise BeyondSightError(f"{what} {p}: is a directory, not a file")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent  # write_text_atomic creates the missing folders below this one
    if not parent.is_dir():
        raise BeyondSightError(f"{what} {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BeyondSightError(f"{what} {p}: {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise BeyondSightError(f"{what} {p}: not writable")
    return p


def is_json_real(x: Any) -> bool:
    """A JSON number that converts to a float64: not a boolean, not an integer beyond float range
    (``math.isfinite`` and ``float`` raise ``OverflowError`` on those)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return not isinstance(x, int) or abs(x) <= sys.float_info.max


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically (parent folders are created); a symbolic link is
    followed, so its target is replaced and the link kept."""
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_json_atomic(path: str | os.PathLike[str], obj: Any, indent: int | None = None) -> Path:
    """Write ``obj`` as strict JSON (NaN refused) atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=indent, allow_nan=False))


def save_figure_atomic(fig: Any, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    if path.is_symlink():  # as `write_text_atomic`: replace the target, keep the link
        path = path.resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
