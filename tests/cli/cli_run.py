"""How the command-line fuzz tests run a command and what every failure must look like (not a test
module): exit code 2, one line on stderr that names the file (and the field where there is one),
and nothing left at the output path or as a hidden temp file beside it."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from pathlib import Path

from beyondsight.cli import main


def run(argv: Sequence[str]) -> tuple[int, str]:
    """Exit code and stderr of ``beyondsight ARGV`` run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([str(a) for a in argv])
    return code, err.getvalue()


def leftovers(folder: Path) -> list[str]:
    """Hidden temp files and folders (``.NAME.tmp...``, ``.NAME.old-...``) under ``folder``."""
    return sorted(str(p) for p in folder.rglob(".*") if ".tmp" in p.name or ".old-" in p.name)


def assert_refused(
    code: int, err: str, *names: str, outputs: Sequence[Path] = (), root: Path | None = None
) -> str:
    """A bad-input failure: exit 2, one error line naming every string of ``names``, no output written;
    returns that line."""
    # progress bars may come before it; the error itself is one line and there is no traceback
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("beyondsight ")]
    assert code == 2, f"exit {code}: {err[-2000:]}"
    assert len(lines) == 1 and "Traceback" not in err, err
    for name in names:
        assert name in lines[0], f"{name!r} not in {lines[0]!r}"
    for out in outputs:
        assert not out.exists(), f"{out} was written"
    if root is not None:
        assert leftovers(root) == []
    return lines[0]
