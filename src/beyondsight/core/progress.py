"""Progress bars that read well in a terminal and in a log file alike.

In a terminal this is a plain `tqdm` bar. When stderr is not a terminal (``make demo > log 2>&1``, a
CI log, a child process whose output is piped), tqdm's carriage-return redraws would pile up on one
line, so the bar instead writes one complete line (``desc: done/total [elapsed<ETA, rate]``) at most
every `LOG_INTERVAL_S` seconds, and one at the end.
"""

from __future__ import annotations

import sys
from typing import Any, Final, TextIO

#: seconds between two progress lines in a log file.
LOG_INTERVAL_S: Final[float] = 30.0


class _LineWriter:
    """A file for tqdm that turns each redraw into one line."""

    def __init__(self, out: TextIO) -> None:
        self.out = out

    def write(self, s: str) -> int:
        text = s.replace("\r", "").replace("\x1b[A", "").strip()
        if text:
            self.out.write(text + "\n")
            self.out.flush()
        return len(s)

    def flush(self) -> None:
        self.out.flush()


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, **kw: Any) -> Any:
    """A `tqdm` bar over ``total`` items (see the module docstring); ``enabled`` False: silent."""
    from tqdm import tqdm

    err = sys.stderr
    if not enabled:
        return tqdm(total=total, desc=desc, unit=unit, disable=True, **kw)
    if err is not None and hasattr(err, "isatty") and err.isatty():
        return tqdm(total=total, desc=desc, unit=unit, file=err, **kw)
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=_LineWriter(err or sys.stdout),
        mininterval=LOG_INTERVAL_S,
        maxinterval=LOG_INTERVAL_S,
        ascii=True,
        ncols=100,
        **kw,
    )
