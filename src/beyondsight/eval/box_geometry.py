"""The devkit's per-box geometry, bit for bit: yaw from the rotation quaternion and the BEV distance
to the ego. Detection's orientation error and every range filter depend on the last bit of these,
so they repeat the devkit's own floating-point operations rather than a closed form."""

from __future__ import annotations

import numpy as np

from beyondsight.core.types import NDArrayFloat, NDArrayInt


def devkit_yaw(q: NDArrayFloat) -> NDArrayFloat:
    """Yaw (N,) of quaternions (N, 4) with the devkit's floating-point operations, bit for bit.

    The devkit computes ``quaternion_yaw(Quaternion(q))``: pyquaternion normalises unless
    ``|1 - q.q| < 1e-14``, forms the rotation matrix as the 4x4 product ``Q(q) @ Qbar(q)^T`` and
    takes ``atan2`` of ``R @ [1, 0, 0]``. The same batched BLAS products are used here;
    `core.geometry.quaternion_to_yaw` (closed form) agrees to ~1e-16 but not in the last bit.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        return np.zeros(0)
    ss = np.matmul(q[:, None, :], q[:, :, None])[:, 0, 0]
    n = np.sqrt(ss)
    scale = ~(np.abs(1.0 - ss) < 1e-14) & (n > 0)
    q = np.where(scale[:, None], q / np.where(n > 0, n, 1.0)[:, None], q)
    a, b, c, d = q.T
    qm = np.stack(
        [
            np.stack([a, -b, -c, -d], -1),
            np.stack([b, a, -d, c], -1),
            np.stack([c, d, a, -b], -1),
            np.stack([d, -c, b, a], -1),
        ],
        -2,
    )
    qbar_t = np.stack(
        [
            np.stack([a, b, c, d], -1),
            np.stack([-b, a, -d, c], -1),
            np.stack([-c, d, a, -b], -1),
            np.stack([-d, -c, b, a], -1),
        ],
        -2,
    )
    r = np.ascontiguousarray(np.matmul(qm, qbar_t)[:, 1:, 1:])
    v = np.matmul(r, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(v[:, 1], v[:, 0])


def ego_dist(translation: NDArrayFloat, ego: NDArrayFloat, sample: NDArrayInt) -> NDArrayFloat:
    # devkit add_center_dist + EvalBox.ego_dist: sqrt(sum(ego_translation[:2] ** 2)).
    d = translation[:, :2] - ego[sample, :2]
    return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
