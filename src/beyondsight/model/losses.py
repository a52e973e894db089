"""Losses and Hungarian matching: SparseDrive's objectives with the paper's permanence-aware targets.

Objective (paper Sec. 4 "Optimization"; no map head and no depth head here):
``L = L_det + L'_det + L'_motion + L_plan`` with ``L'_det = L_det(G_all) + lambda_obs L_obs``.

- ``L_det``: every Observation Decoder layer, supervised on observable GT only (G_obs).
- ``L'_det``: the Temporal Prior Decoder (samples with history only) and the Posterior Fusion Decoder,
  supervised on G_all = observable and unobservable GT; ``L_obs`` = BCE of the observability logit
  of each fusion query matched to a GT box, target o_t (normalised by the number of matches).
- ``L'_motion``: winner-takes-all motion loss of the posterior queries matched to G_all when
  ``unobs_supervision`` is on, to G_obs otherwise; ``L_plan``: plan mode and trajectory, ego status.

Per decoder output and sample: Hungarian assignment (scipy) with cost
``2.0 * focal cost at the GT class + 0.25 * weighted L1`` (weights 2, 2, 2 on x, y, z, 0.5 on the
log sizes, 0 on yaw and velocity). Losses: sigmoid focal classification (alpha 0.25, gamma 2,
weight 2) over all queries; weighted L1 on the 10 supervised box dims of the matched ones (weight
0.25; traffic cones ignore yaw, a barrier's yaw target flips when it disagrees); centerness BCE
(target ``exp(-|dxyz|)``; with ``hidden_centerness="tolerance"`` the error beyond a hidden box's
adaptive tolerance, `tolerance_slack`) and yawness focal (target ``cos-sim > 0``). Every term is averaged over the
number of matched GT boxes in the batch (at least 1). Motion / plan: the mode nearest the truth
(mean L2 over valid steps) wins; focal on the mode scores (weights 0.2 / 0.5) and L1 on the
winner's positions (0.2 / 1.0); ego status L1 (1.0). GT farther than 55 m is dropped (SparseDrive).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model.anchors import COS_YAW, SIN_YAW, SUPERVISED_DIMS, X, Z, encode_boxes
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import LossConfig

TRAIN_GT_MAX_DISTANCE: Final[float] = 55.0
#: a query's assignment is carried to the next frame only when its centre was this close to its GT
#: (a poor Hungarian match early in training must not be locked in)
TRACK_RECORD_GATE_M: Final[float] = 2.0
#: a propagated slot keeps its GT track only while its centre is within this distance of it
TRACK_KEEP_GATE_M: Final[float] = 5.0
_CONE: Final[int] = DETECTION_NAMES.index("traffic_cone")
_BARRIER: Final[int] = DETECTION_NAMES.index("barrier")
_EPS: Final[float] = 1e-8


@dataclass
class Targets:
    """One sample's GT subset: ``boxes (M, 9)``, ``labels (M,)``, ``observable (M,)``, ``index (M,)``
    (positions in the batch's GT list, to look up futures), ``track_ids (M,)`` (-1 when unknown),
    ``slack (M,)`` metres of position error the centerness target forgives (None: none)."""

    boxes: Tensor
    labels: Tensor
    observable: Tensor
    index: Tensor
    track_ids: Tensor | None = None
    slack: Tensor | None = None

    def subset(self, rows: Tensor) -> Targets:
        """The targets at positions ``rows`` of this subset."""
        ids = None if self.track_ids is None else self.track_ids[rows]
        slack = None if self.slack is None else self.slack[rows]
        return Targets(
            self.boxes[rows], self.labels[rows], self.observable[rows], self.index[rows], ids, slack
        )


def select_targets(
    boxes: list[Tensor],
    labels: list[Tensor],
    observable: list[Tensor] | None,
    only_observable: bool,
    track_ids: list[Tensor] | None = None,
    slack: list[Tensor] | None = None,
) -> list[Targets]:
    """Per sample, GT within 55 m, observable only or all; ``slack`` per GT box (`tolerance_slack`)."""
    out = []
    for i, (b, lab) in enumerate(zip(boxes, labels, strict=True)):
        obs = torch.ones(len(b), dtype=torch.bool, device=b.device) if observable is None else observable[i]
        keep = b[:, :2].norm(dim=-1) <= TRAIN_GT_MAX_DISTANCE
        if only_observable:
            keep = keep & obs
        idx = keep.nonzero().squeeze(-1)
        ids = None if track_ids is None else track_ids[i][idx].long()
        sl = None if slack is None else slack[i][idx]
        out.append(
            Targets(
                boxes=b[idx], labels=lab[idx].long(), observable=obs[idx], index=idx, track_ids=ids, slack=sl
            )
        )
    return out


def tolerance_slack(unobs_state: Tensor, labels: Tensor, coefficients: Tensor) -> Tensor:
    """The evaluation's adaptive tolerance ``alpha t + beta v t + gamma a t^2`` (`eval.tolerance_apply`)
    of each GT box: ``unobs_state (M, 3)`` t, |v|, |a|; ``coefficients (C, 3)`` per class. An
    observable box (t = 0) gets 0."""
    t, v, a = unobs_state.unbind(-1)
    c = coefficients.to(unobs_state)[labels]
    return c[:, 0] * t + c[:, 1] * v * t + c[:, 2] * a * t * t


def focal_cost(logits: Tensor, labels: Tensor, alpha: float, gamma: float) -> Tensor:
    """DETR-style focal classification cost ``(N, M)`` of predicting each GT label."""
    p = logits.sigmoid()[:, labels]
    neg = (1 - alpha) * p.pow(gamma) * -(1 - p + _EPS).log()
    pos = alpha * (1 - p).pow(gamma) * -(p + _EPS).log()
    return pos - neg


def hungarian(cost: Tensor) -> tuple[Tensor, Tensor]:
    """Optimal one-to-one assignment of a ``(N, M)`` cost: (row indices, column indices)."""
    if cost.numel() == 0:
        e = torch.zeros(0, dtype=torch.long, device=cost.device)
        return e, e
    rows, cols = linear_sum_assignment(np.nan_to_num(cost.detach().cpu().double().numpy(), nan=1e6))
    dev = cost.device
    return torch.as_tensor(rows, dtype=torch.long, device=dev), torch.as_tensor(
        cols, dtype=torch.long, device=dev
    )


def box_targets(boxes: Tensor, labels: Tensor, pred: Tensor) -> tuple[Tensor, Tensor]:
    """Encoded targets ``(M, 10)`` and per-target dim weights ``(M, 10)`` (cone yaw 0, barrier flip)."""
    tgt = encode_boxes(boxes)[:, :SUPERVISED_DIMS]
    w = torch.ones_like(tgt)
    cone = labels == _CONE
    w[cone, SIN_YAW] = 0
    w[cone, COS_YAW] = 0
    cos_sim = pred[:, SIN_YAW] * tgt[:, SIN_YAW] + pred[:, COS_YAW] * tgt[:, COS_YAW]
    flip = (labels == _BARRIER) & (cos_sim.detach() < 0)
    tgt = tgt.clone()
    tgt[flip, SIN_YAW : COS_YAW + 1] = -tgt[flip, SIN_YAW : COS_YAW + 1]
    return tgt, w


def tracked_pairs(
    prev_gt_ids: Tensor, track_ids: Tensor | None, centres: Tensor, gt_centres: Tensor
) -> tuple[Tensor, Tensor]:
    """(slot, target) pairs where propagated slot ``k`` (``prev_gt_ids (K,)``, -1 none) was assigned
    last frame to a GT track that is among this frame's targets (``track_ids (M,)``) and its centre
    (``centres (K, 2)``) is within `TRACK_KEEP_GATE_M` of that target's (``gt_centres (M, 2)``)."""
    dev = prev_gt_ids.device
    if track_ids is None or len(track_ids) == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        return e, e
    hit = (prev_gt_ids[:, None] == track_ids[None, :]) & (prev_gt_ids[:, None] >= 0)
    slots, rows = hit.nonzero(as_tuple=True)
    near = (centres[slots] - gt_centres[rows]).norm(dim=-1) <= TRACK_KEEP_GATE_M
    return slots[near], rows[near]


def match(
    det: DetOutput, targets: list[Targets], cfg: LossConfig, prev_gt_ids: Tensor | None = None
) -> list[tuple[Tensor, Tensor]]:
    """Assignment per sample: (query indices, target indices).

    Hungarian on the cost in the module doc. With ``prev_gt_ids (B, K)`` (the GT track id each
    propagated slot ``k < K`` was assigned to last frame) an *unobservable* target whose track a
    propagated slot carried is assigned to that slot first, and the Hungarian assignment places the
    other targets on the other slots: the hypothesis that carried an actor into occlusion is the one
    supervised to keep it (the paper's supervision at unobservable timestamps). Observable targets
    always go through Hungarian, as in SparseDrive. Why not Hungarian alone: a hidden actor's
    propagated slot then competes with any query that happens to lie closer, and the temporal path
    learns to let actors go (measured with `benchmarks/probe_persistence.py`, docs/experiments.md). Why not
    for observable targets too (MOTR's tracklet-aware assignment): with 3.75 epochs on 2 CPU cores it
    made fresh and propagated queries conflict and cut mAP from 0.11 to 0.04 (docs/experiments.md).
    """
    out = []
    dim_w = det.anchor.new_tensor(cfg.match_dim_weights)
    for b, t in enumerate(targets):
        if len(t.boxes) == 0:
            e = torch.zeros(0, dtype=torch.long, device=det.cls.device)
            out.append((e, e))
            continue
        with torch.no_grad():
            cls_cost = focal_cost(det.cls[b], t.labels, cfg.focal_alpha, cfg.focal_gamma)
            tgt = encode_boxes(t.boxes)[:, :SUPERVISED_DIMS]
            pred = det.anchor[b, :, :SUPERVISED_DIMS]
            reg_cost = ((pred[:, None] - tgt[None]).abs() * dim_w).sum(-1)
            cost = cfg.match_cls_weight * cls_cost + cfg.match_box_weight * reg_cost
        if prev_gt_ids is None:
            out.append(hungarian(cost))
            continue
        k = prev_gt_ids.shape[1]
        hidden_ids = None if t.track_ids is None else torch.where(t.observable, -2, t.track_ids)
        slots, rows = tracked_pairs(
            prev_gt_ids[b], hidden_ids, det.anchor[b, :k, X : X + 2].detach(), t.boxes[:, :2]
        )
        free_q = torch.ones(cost.shape[0], dtype=torch.bool, device=cost.device)
        free_t = torch.ones(cost.shape[1], dtype=torch.bool, device=cost.device)
        free_q[slots] = False
        free_t[rows] = False
        if cfg.uncarried_hidden == "ignore":
            free_t &= t.observable  # a hidden actor no slot carried: nothing to keep, not a target
        qf, tf = free_q.nonzero().squeeze(-1), free_t.nonzero().squeeze(-1)
        qi, ti = hungarian(cost[qf][:, tf])
        out.append((torch.cat([slots, qf[qi]]), torch.cat([rows, tf[ti]])))
    return out


def assigned_track_ids(
    det: DetOutput,
    targets: list[Targets],
    matches: list[tuple[Tensor, Tensor]],
    prev_gt_ids: Tensor | None = None,
) -> Tensor | None:
    """``(B, N)`` GT track id of each query under ``matches`` (-1 unassigned); None without ids.

    ``det`` (the matched output): a match is recorded when its centre lies within
    `TRACK_RECORD_GATE_M` of the GT, or when the query is a propagated slot that already carried
    that track (``prev_gt_ids (B, K)``): a hidden actor's assignment then survives the drift of a
    long occlusion (`match` still drops it beyond `TRACK_KEEP_GATE_M`). Without the second rule,
    more than half of the hidden training targets lost their carrier (docs/experiments.md)."""
    if any(t.track_ids is None for t in targets):
        return None
    ids = torch.full(det.cls.shape[:2], -1, dtype=torch.long, device=det.cls.device)
    for b, (t, (qi, ti)) in enumerate(zip(targets, matches, strict=True)):
        assert t.track_ids is not None
        tid = t.track_ids[ti]
        keep = (det.anchor[b, qi, X : X + 2].detach() - t.boxes[ti, :2]).norm(dim=-1) <= TRACK_RECORD_GATE_M
        if prev_gt_ids is not None:
            k = prev_gt_ids.shape[1]
            carried = (qi < k) & (prev_gt_ids[b, qi.clamp(max=k - 1)] == tid) & (tid >= 0)
            keep = keep | carried
        ids[b, qi[keep]] = tid[keep]
    return ids


def sigmoid_focal(
    logits: Tensor, targets: Tensor, alpha: float, gamma: float, weight: Tensor | None = None
) -> Tensor:
    """Summed sigmoid focal loss (RetinaNet); ``targets`` in [0, 1], same shape as ``logits``;
    ``weight`` (broadcastable) scales each element."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    a_t = alpha * targets + (1 - alpha) * (1 - targets)
    loss = a_t * (1 - p_t).pow(gamma) * ce
    return (loss if weight is None else loss * weight).sum()


def detection_loss(
    det: DetOutput,
    targets: list[Targets],
    matches: list[tuple[Tensor, Tensor]],
    cfg: LossConfig,
    sample_mask: Tensor | None = None,
) -> dict[str, Tensor]:
    """Focal cls, weighted L1 box, centerness and yawness of one decoder output (see module doc).

    ``sample_mask (B,)``: samples that count (all by default).
    """
    b = det.cls.shape[0]
    keep = torch.ones(b, dtype=torch.bool, device=det.cls.device) if sample_mask is None else sample_mask
    cls_t = torch.zeros_like(det.cls)
    preds, tgts, wts, labels, qual, slacks = [], [], [], [], [], []
    for i, (t, (qi, ti)) in enumerate(zip(targets, matches, strict=True)):
        if not bool(keep[i]) or len(qi) == 0:
            continue
        cls_t[i, qi, t.labels[ti]] = 1.0
        pred = det.anchor[i, qi, :SUPERVISED_DIMS]
        tgt, w = box_targets(t.boxes[ti], t.labels[ti], pred)
        preds.append(pred)
        tgts.append(tgt)
        wts.append(w)
        labels.append(t.labels[ti])
        if det.quality is not None:
            qual.append(det.quality[i, qi])
            slacks.append(pred.new_zeros(len(qi)) if t.slack is None else t.slack[ti].to(pred))
    num = max(sum(len(p) for p in preds), 1)
    cls_logits = det.cls[keep]
    class_w = None if cfg.class_weights is None else det.cls.new_tensor(cfg.class_weights)
    cls_w = None
    if class_w is not None:  # a positive entry of class c counts class_w[c]; negatives count 1
        cls_w = 1.0 + cls_t[keep] * (class_w - 1.0)
    loss_cls = sigmoid_focal(cls_logits, cls_t[keep], cfg.focal_alpha, cfg.focal_gamma, cls_w) / num
    out = {"cls": cfg.cls_weight * loss_cls}
    if not preds:
        zero = det.anchor.sum() * 0.0
        out["box"] = zero
        if det.quality is not None:
            out["cns"] = zero + det.quality.sum() * 0.0
            out["yns"] = out["cns"]
        return out
    pred, tgt, w = torch.cat(preds), torch.cat(tgts), torch.cat(wts)
    target_w = None if class_w is None else class_w[torch.cat(labels)]  # (M,) each target's class weight
    if target_w is not None:
        w = w * target_w[:, None]
    dim_w = pred.new_tensor(cfg.box_dim_weights)
    out["box"] = cfg.box_weight * ((pred - tgt).abs() * w * dim_w).sum() / num
    if det.quality is not None:
        q = torch.cat(qual)
        err = (pred[:, X : Z + 1] - tgt[:, X : Z + 1]).detach().norm(dim=-1)
        cns_t = torch.exp(-(err - torch.cat(slacks)).clamp_min(0.0))
        cns = F.binary_cross_entropy_with_logits(q[:, 0], cns_t, weight=target_w, reduction="sum")
        out["cns"] = cfg.centerness_weight * cns / num
        cos_sim = (pred[:, SIN_YAW : COS_YAW + 1] * tgt[:, SIN_YAW : COS_YAW + 1]).sum(-1).detach()
        yns_t = (cos_sim > 0).to(q.dtype)
        yns = sigmoid_focal(q[:, 1], yns_t, cfg.focal_alpha, cfg.focal_gamma, target_w)
        out["yns"] = cfg.yawness_weight * yns / num
    return out


def observability_loss(
    logits: Tensor, targets: list[Targets], matches: list[tuple[Tensor, Tensor]], weight: float
) -> Tensor:
    """lambda_obs * BCE(o_hat, o) over the queries matched to G_all, averaged over matches."""
    pl, tl = [], []
    for i, (t, (qi, ti)) in enumerate(zip(targets, matches, strict=True)):
        pl.append(logits[i, qi])
        tl.append(t.observable[ti].to(logits.dtype))
    p, tt = torch.cat(pl), torch.cat(tl)
    if len(p) == 0:
        return logits.sum() * 0.0
    return weight * F.binary_cross_entropy_with_logits(p, tt, reduction="sum") / len(p)


def winner_takes_all(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    scores: Tensor,
    cls_weight: float,
    reg_weight: float,
    cfg: LossConfig,
    cls_loss: str = "focal",
) -> tuple[Tensor, Tensor]:
    """WTA over modes: ``pred (A, M, T, 2)``, ``target (A, T, 2)``, ``mask (A, T)``, ``scores (A, M)``.

    Returns (mode loss: sigmoid focal, or softmax cross-entropy with ``cls_loss="ce"``; L1 loss of
    the winner), each averaged over the A trajectories.
    """
    if len(pred) == 0:
        zero = pred.sum() * 0.0 + scores.sum() * 0.0
        return zero, zero
    m = mask.to(pred.dtype)
    dist = (pred - target[:, None]).norm(dim=-1)  # (A, M, T)
    mean = (dist * m[:, None]).sum(-1) / m.sum(-1, keepdim=True).clamp_min(1)
    best = mean.argmin(dim=1)
    if cls_loss == "ce":
        loss_cls = F.cross_entropy(scores, best)
    else:
        onehot = F.one_hot(best, pred.shape[1]).to(scores.dtype)
        loss_cls = sigmoid_focal(scores, onehot, cfg.focal_alpha, cfg.focal_gamma) / len(pred)
    win = pred[torch.arange(len(pred)), best]
    loss_reg = ((win - target).abs() * m[..., None]).sum() / m.sum().clamp_min(1)
    return cls_weight * loss_cls, reg_weight * loss_reg


def motion_loss(
    motion_cls: Tensor,
    motion_reg: Tensor,
    targets: list[Targets],
    matches: list[tuple[Tensor, Tensor]],
    gt_future: list[Tensor],
    gt_future_mask: list[Tensor],
    cfg: LossConfig,
) -> dict[str, Tensor]:
    """WTA motion loss of the matched agents; targets relative to the GT centre (ego-frame axes)."""
    preds, tgts, masks, scores = [], [], [], []
    for i, (t, (qi, ti)) in enumerate(zip(targets, matches, strict=True)):
        gi = t.index[ti]
        fut, fm = gt_future[i][gi], gt_future_mask[i][gi].to(torch.bool)
        ok = fm.any(dim=-1)
        rel = fut - t.boxes[ti, None, :2]
        preds.append(motion_reg[i, qi[ok]])
        tgts.append(rel[ok])
        masks.append(fm[ok])
        scores.append(motion_cls[i, qi[ok]])
    pred, tgt, mask, score = torch.cat(preds), torch.cat(tgts), torch.cat(masks), torch.cat(scores)
    lc, lr = winner_takes_all(pred, tgt, mask, score, cfg.motion_cls_weight, cfg.motion_reg_weight, cfg)
    return {"motion_cls": lc, "motion_reg": lr}


def planning_loss(
    plan_cls: Tensor,
    plan_reg: Tensor,
    ego_status: Tensor,
    command: Tensor,
    ego_future: Tensor,
    ego_future_mask: Tensor,
    ego_status_gt: Tensor,
    cfg: LossConfig,
) -> dict[str, Tensor]:
    """WTA over the command's plan modes, and the ego-status L1."""
    idx = torch.arange(len(command), device=command.device)
    pred, scores = plan_reg[idx, command], plan_cls[idx, command]
    mask = ego_future_mask.to(torch.bool)
    ok = mask.any(dim=-1)
    lc, lr = winner_takes_all(
        pred[ok],
        ego_future[ok],
        mask[ok],
        scores[ok],
        cfg.plan_cls_weight,
        cfg.plan_reg_weight,
        cfg,
        cls_loss=cfg.plan_cls_loss,
    )
    status = cfg.ego_status_weight * (ego_status - ego_status_gt).abs().mean()
    return {"plan_cls": lc, "plan_reg": lr, "ego_status": status}
