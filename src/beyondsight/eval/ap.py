"""Average precision and TP errors of one class at one threshold: nuscenes-devkit 1.2.0's
`accumulate`, `calc_ap` and `calc_tp` (nuscenes.eval.detection.algo) after matching, and the
per-match TP errors.

Detection and motion both score their matches with these steps, so they live apart from either.
Every floating-point operation is the devkit's own, in the devkit's order (see `detection`'s
docstring for the definitions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from beyondsight.core.types import NDArrayBool, NDArrayFloat
from beyondsight.eval.inputs import BoxArrays
from beyondsight.eval.matching import norm2d

TP_METRICS: Final[tuple[str, ...]] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
#: devkit `detection_cvpr_2019`.
MIN_RECALL: Final[float] = 0.1
MIN_PRECISION: Final[float] = 0.1
#: number of interpolation points of the devkit's `DetectionMetricData`.
N_INTERP: Final[int] = 101


def cummean(x: NDArrayFloat) -> NDArrayFloat:
    """devkit `common.utils.cummean`."""
    if np.sum(np.isnan(x)) == len(x):
        return np.ones(len(x))
    sum_vals = np.nancumsum(x.astype(float))
    count_vals = np.cumsum(~np.isnan(x))
    return np.divide(sum_vals, count_vals, out=np.zeros_like(sum_vals), where=count_vals != 0)


@dataclass(frozen=True)
class MetricData:
    """The devkit's `DetectionMetricData`: 101 interpolated precision, confidence and errors."""

    precision: NDArrayFloat
    confidence: NDArrayFloat
    errors: dict[str, NDArrayFloat]

    @classmethod
    def no_predictions(cls) -> MetricData:
        ones = np.ones(N_INTERP)
        return cls(np.zeros(N_INTERP), np.zeros(N_INTERP), {m: ones for m in TP_METRICS})

    @property
    def max_recall_ind(self) -> int:
        non_zero = np.nonzero(self.confidence)[0]
        return 0 if len(non_zero) == 0 else int(non_zero[-1])


def accumulate(
    is_tp: NDArrayBool, conf: NDArrayFloat, npos: int, match_errors: dict[str, NDArrayFloat] | None
) -> MetricData:
    """devkit `accumulate` after matching: ``is_tp`` / ``conf`` (M,) in processing order,
    ``match_errors`` {metric: (number of TP,)} in the same order (None: not needed)."""
    if npos == 0 or not is_tp.any():
        return MetricData.no_predictions()
    tp = np.cumsum(is_tp.astype(np.int64)).astype(float)
    fp = np.cumsum((~is_tp).astype(np.int64)).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, N_INTERP)
    precision = np.interp(rec_interp, rec, prec, right=0)
    confidence = np.interp(rec_interp, rec, conf, right=0)
    errors: dict[str, NDArrayFloat] = {}
    if match_errors is not None:
        match_conf = conf[is_tp]
        for key, values in match_errors.items():
            tmp = cummean(values)
            errors[key] = np.interp(confidence[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricData(precision, confidence, errors)


def calc_ap(md: MetricData, min_recall: float = MIN_RECALL, min_precision: float = MIN_PRECISION) -> float:
    """devkit `calc_ap`."""
    prec = np.copy(md.precision)
    prec = prec[round(100 * min_recall) + 1 :]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: MetricData, metric_name: str, min_recall: float = MIN_RECALL) -> float:
    """devkit `calc_tp`."""
    first_ind = round(100 * min_recall) + 1
    last_ind = md.max_recall_ind
    if last_ind < first_ind:
        return 1.0
    return float(np.mean(md.errors[metric_name][first_ind : last_ind + 1]))


def match_tp_errors(
    gt: BoxArrays,
    preds: BoxArrays,
    pred_idx: npt.NDArray[np.int64],
    gt_idx: npt.NDArray[np.int64],
    period: float,
) -> dict[str, NDArrayFloat]:
    """Per-match errors as the devkit's `center_distance`, `velocity_l2`, `scale_iou`, `yaw_diff`,
    `attr_acc` compute them."""
    b = gt
    trans = norm2d(preds.translation[pred_idx, :2] - b.translation[gt_idx, :2])
    vel = norm2d(preds.velocity[pred_idx] - b.velocity[gt_idx])
    sa, sr = b.size[gt_idx], preds.size[pred_idx]
    mn = np.minimum(sa, sr)
    inter = mn[:, 0] * mn[:, 1] * mn[:, 2]
    union = sa[:, 0] * sa[:, 1] * sa[:, 2] + sr[:, 0] * sr[:, 1] * sr[:, 2] - inter
    scale = 1 - inter / union
    diff = np.mod(b.yaw[gt_idx] - preds.yaw[pred_idx] + period / 2, period) - period / 2
    diff = np.where(diff > np.pi, diff - 2 * np.pi, diff)
    orient = np.abs(diff)
    ga, pa = b.attribute[gt_idx], preds.attribute[pred_idx]
    attr = np.where(ga == -1, np.nan, 1 - (ga == pa).astype(float))
    return {"trans_err": trans, "vel_err": vel, "scale_err": scale, "orient_err": orient, "attr_err": attr}
