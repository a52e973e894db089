"""Writing LiDAR sweeps as nuScenes ``.pcd.bin`` files (float32 rows of five)."""

from __future__ import annotations

import os
import tempfile

import numpy as np


def write_pcd_bin(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write nuScenes ``.pcd.bin`` rows (float32, 5 per point) atomically (temp file + ``os.replace``).

    Atomic so that a crashed or parallel writer never leaves a truncated file that a later reader
    would silently reshape into wrong points.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 5:
        raise ValueError(f"points must be (P, 5), got shape {pts.shape}")
    data = np.ascontiguousarray(pts, dtype=np.float32).tobytes()
    target = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(target))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pcd.bin", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
