"""``sim_truth.json`` (docs/design.md §3.1): the simulator's true states of every actor, read and checked.

It sits in a version folder beside the tables, so `permanence.validate`, the extension's truth
report and `viz.scene` all read it through `check_truth_records`: a truncated or malformed file is
one line naming the file, the record and the field, not a traceback from deep inside.
"""

from __future__ import annotations

import math
import os
from typing import Any, Final

from ..core.errors import BeyondSightError
from ..core.io import is_json_real

#: the fields a truth record must have (the simulator writes more).
FIELDS: Final[tuple[str, ...]] = ("sample_token", "instance_token", "translation", "released", "in_scene")


def check_truth_records(data: Any, path: str | os.PathLike[str]) -> list[dict]:
    """``data`` (the parsed file) as its list of records, or a one-line `BeyondSightError`."""
    where = os.fspath(path)
    if not isinstance(data, list):
        raise BeyondSightError(f"{where}: must be a list of records, got {type(data).__name__}")
    for i, r in enumerate(data):
        if not isinstance(r, dict):
            raise BeyondSightError(f"{where}: record #{i}: must be an object")
        missing = next((f for f in FIELDS if f not in r), None)
        if missing is not None:
            raise BeyondSightError(f"{where}: record #{i}: field {missing!r}: missing")
        t = r["translation"]
        if not (isinstance(t, list) and len(t) >= 2 and all(is_json_real(x) and math.isfinite(x) for x in t)):
            raise BeyondSightError(
                f"{where}: record #{i}: field 'translation': must be finite numbers, got {t!r}"
            )
    return data


def read_sim_truth(path: str | os.PathLike[str]) -> list[dict]:
    """The checked records of the ``sim_truth.json`` at ``path``."""
    from ..core.io import read_json

    return check_truth_records(read_json(path, "sim truth"), path)
