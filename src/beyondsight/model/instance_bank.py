"""The temporal state of the streaming model, as an explicit value, and SparseDrive's instance bank.

SparseDrive keeps its cache inside the head (``InstanceBank``, ``InstanceQueue``); here the cache is a
`TemporalState` the caller passes in and gets back (STYLE.md "Explicit state"), reset per sample at a
scene start or when more than ``max_time_interval`` (2 s) passed.

Instance bank rules (SparseDrive ``instance_bank.py``):
- propagation: cached anchors move at constant velocity for dt, then by the ego motion
  (`anchors.propagate_anchors`);
- caching at the end of a frame: ``conf = sigmoid(max cls)``; for the K propagated slots
  ``conf = max(prev_conf * decay, conf)``; keep the top K (600) with their features and anchors;
- track ids: propagated slots inherit their id, any other slot whose confidence reaches the tracking
  threshold gets a new id (per-stream counter), the rest -1.

BeyondSight caches its posterior set the same way and, in addition, each cached instance's top-mode
motion query and forecast, which the Temporal Prior Decoder consumes at the next frame.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from beyondsight.model.anchors import STATE_DIMS, propagate_anchors


@dataclass
class Propagated:
    """K instances carried into the current frame: ``feature (B, K, D)``, ``anchor (B, K, 11)`` in the
    current ego frame, ``valid (B,)`` whether the sample has history at all."""

    feature: Tensor
    anchor: Tensor
    valid: Tensor


@dataclass
class TemporalState:
    """Everything a stream carries from one frame to the next (all detached).

    Cache (the previous posterior's top K): ``feature (B, K, D)``, ``anchor (B, K, 11)`` in the ego
    frame it was cached in, ``confidence (B, K)``, ``track_ids (B, K)``; ``next_id (B,)`` the next free
    track id; ``valid (B,)`` whether the cache holds a previous frame of the same scene.
    Motion of the cached instances (None when the motion head did not run): ``motion_query (B, K, D)``
    and ``motion_traj (B, K, T, 2)`` top-mode future positions in that previous ego frame.
    ``cls (B, K, C)``: the cached instances' class logits (None before the first frame), the base of
    the Temporal Prior Decoder's existence logits. ``evidence (B, K, 3)`` (``prior_evidence`` only):
    see `update_evidence`.
    Training only (track-consistent assignment, `losses.match`): ``source (B, K)`` the posterior slot
    each cached instance came from, and ``gt_ids (B, K)`` the GT track id it was assigned to in that
    frame (-1: none), set by `with_assignment` after the loss; None at inference.
    Instance queue (motion head, SparseDrive's InstanceQueue): the last Q frames' N posterior slots,
    oldest first, anchors compensated into the current frame: ``queue_feature (B, Q, N, D)``,
    ``queue_anchor (B, Q, N, 11)``, ``queue_ids (B, Q, N)``, ``queue_valid (B, Q)``; the ego query's
    history ``ego_queue (B, Q, D)`` and its last predicted status ``ego_status (B, 6)``.
    """

    feature: Tensor
    anchor: Tensor
    confidence: Tensor
    track_ids: Tensor
    next_id: Tensor
    valid: Tensor
    queue_feature: Tensor
    queue_anchor: Tensor
    queue_ids: Tensor
    queue_valid: Tensor
    ego_queue: Tensor
    ego_status: Tensor
    motion_query: Tensor | None = None
    motion_traj: Tensor | None = None
    cls: Tensor | None = None
    evidence: Tensor | None = None
    source: Tensor | None = None
    gt_ids: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.valid.shape[0])

    @staticmethod
    def empty(
        batch_size: int,
        num_instances: int,
        embed_dims: int,
        queue_length: int,
        device: torch.device,
        num_queries: int | None = None,
    ) -> TemporalState:
        """A state with no history for any sample (``num_queries``, the queue width, defaults to K)."""
        b, k, d, q = batch_size, num_instances, embed_dims, queue_length
        n = k if num_queries is None else num_queries
        return TemporalState(
            feature=torch.zeros(b, k, d, device=device),
            anchor=torch.zeros(b, k, STATE_DIMS, device=device),
            confidence=torch.zeros(b, k, device=device),
            track_ids=torch.full((b, k), -1, dtype=torch.long, device=device),
            next_id=torch.zeros(b, dtype=torch.long, device=device),
            valid=torch.zeros(b, dtype=torch.bool, device=device),
            queue_feature=torch.zeros(b, q, n, d, device=device),
            queue_anchor=torch.zeros(b, q, n, STATE_DIMS, device=device),
            queue_ids=torch.full((b, q, n), -1, dtype=torch.long, device=device),
            queue_valid=torch.zeros(b, q, dtype=torch.bool, device=device),
            ego_queue=torch.zeros(b, q, d, device=device),
            ego_status=torch.zeros(b, 6, device=device),
        )

    def reset(self, mask: Tensor) -> TemporalState:
        """A copy with the samples in ``mask (B,)`` emptied (their id counters keep counting)."""
        keep = ~mask
        m2 = keep[:, None]
        return dataclasses.replace(
            self,
            confidence=self.confidence * m2,
            track_ids=torch.where(m2, self.track_ids, torch.full_like(self.track_ids, -1)),
            valid=self.valid & keep,
            queue_valid=self.queue_valid & m2,
            ego_status=self.ego_status * m2,
            queue_ids=torch.where(keep[:, None, None], self.queue_ids, torch.full_like(self.queue_ids, -1)),
            evidence=None if self.evidence is None else self.evidence * m2[..., None],
            gt_ids=None
            if self.gt_ids is None
            else torch.where(m2, self.gt_ids, torch.full_like(self.gt_ids, -1)),
        )

    def detach(self) -> TemporalState:
        return TemporalState(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).detach())
                for f in dataclasses.fields(self)
            }
        )


def prepare_state(
    state: TemporalState | None,
    scene_start: Tensor,
    dt: Tensor,
    max_time_interval: float,
    num_instances: int,
    embed_dims: int,
    queue_length: int,
    num_queries: int | None = None,
) -> TemporalState:
    """The state to use for this frame: new when None or of another batch size, reset where a scene
    starts or the gap exceeds ``max_time_interval``."""
    b, device = int(dt.shape[0]), dt.device
    if state is None or state.batch_size != b:
        state = TemporalState.empty(b, num_instances, embed_dims, queue_length, device, num_queries)
    return state.reset(scene_start.to(torch.bool) | (dt.abs() > max_time_interval))


def propagate_constant_velocity(state: TemporalState, prev_to_cur: Tensor, dt: Tensor) -> Propagated:
    """SparseDrive's propagation of the cache into the current frame."""
    return Propagated(
        feature=state.feature, anchor=propagate_anchors(state.anchor, prev_to_cur, dt), valid=state.valid
    )


def assign_track_ids(confidence: Tensor, state: TemporalState, threshold: float) -> tuple[Tensor, Tensor]:
    """Track ids ``(B, N)`` of the current slots and the updated id counter ``(B,)``.

    ``confidence (B, N)`` in [0, 1]; slots ``< K`` of valid samples are the propagated instances.
    """
    b, n = confidence.shape
    k = state.track_ids.shape[1]
    ids = torch.full((b, n), -1, dtype=torch.long, device=confidence.device)
    inherited = torch.where(state.valid[:, None], state.track_ids, torch.full_like(state.track_ids, -1))
    ids[:, :k] = inherited
    new = (ids < 0) & (confidence >= threshold)
    order = new.long().cumsum(dim=1) - 1
    ids = torch.where(new, state.next_id[:, None] + order, ids)
    return ids, state.next_id + new.sum(dim=1)


def hand_over_track_ids(
    xy: Tensor, confidence: Tensor, label: Tensor, track_ids: Tensor, k: int, radius: Tensor, threshold: float
) -> Tensor:
    """Track ids ``(B, N)`` after fresh slots take over the ids of the propagated slots they replace.

    A propagated slot (``< k``) whose confidence fell below ``threshold`` while a new fresh slot
    (``>= k``, new id, confident) detects an actor within ``radius[label of the fresh slot]`` of it
    has lost that actor to the fresh query: the fresh slot continues its track id and the propagated
    slot gets -1 (it gets a new id if it is ever confident again). Pairs are mutual nearest
    neighbours, so every id stays unique. Why: an undertrained decoder often lets a fresh query
    take over an observed actor from the slot that carried it, and every such frame was an ID switch
    (docs/experiments.md "Departure 6: track id handover"). Inference only: training never sees these ids.
    ``xy (B, N, 2)`` centres, ``confidence (B, N)``, ``label (B, N)``, ``radius (C,)`` metres."""
    fresh_xy, prop_xy = xy[:, k:], xy[:, :k]
    lost = (confidence[:, :k] < threshold) & (track_ids[:, :k] >= 0)  # (B, K)
    new = (confidence[:, k:] >= threshold) & (track_ids[:, k:] >= 0)  # (B, N-K): fresh ids are new
    dist = torch.cdist(fresh_xy, prop_xy)  # (B, N-K, K)
    ok = new[:, :, None] & lost[:, None, :] & (dist < radius[label[:, k:]][:, :, None])
    dist = torch.where(ok, dist, torch.full_like(dist, float("inf")))
    near_prop, best_prop = dist.min(dim=2)  # (B, N-K) nearest lost slot of each fresh slot
    near_fresh, best_fresh = dist.min(dim=1)  # (B, K) nearest fresh slot of each lost slot
    fresh_idx = torch.arange(fresh_xy.shape[1], device=xy.device)[None]
    mutual = torch.isfinite(near_prop) & (best_fresh.gather(1, best_prop) == fresh_idx)
    ids = track_ids.clone()
    taken = ids[:, :k].gather(1, best_prop)
    ids[:, k:] = torch.where(mutual, taken, ids[:, k:])
    prop_idx = torch.arange(k, device=xy.device)[None]
    released = torch.isfinite(near_fresh) & (best_prop.gather(1, best_fresh) == prop_idx)
    ids[:, :k] = torch.where(released, torch.full_like(ids[:, :k], -1), ids[:, :k])
    return ids


def _gather(x: Tensor, idx: Tensor) -> Tensor:
    shape = idx.shape + x.shape[2:]
    return x.gather(1, idx.view(*idx.shape, *([1] * (x.dim() - 2))).expand(shape))


def cache_instances(
    state: TemporalState,
    feature: Tensor,
    anchor: Tensor,
    cls: Tensor,
    track_ids: Tensor,
    next_id: Tensor,
    decay: float,
    motion_query: Tensor | None = None,
    motion_traj: Tensor | None = None,
    evidence: Tensor | None = None,
) -> TemporalState:
    """The state after this frame: the top K of the N posterior slots by (decayed) confidence.

    The instance queue fields are carried over unchanged (`motion_planning.push_queue` appends).
    """
    k = state.feature.shape[1]
    conf = cls.detach().max(dim=-1).values.sigmoid()
    decayed = torch.maximum(state.confidence * decay, conf[:, :k])
    conf = torch.cat([torch.where(state.valid[:, None], decayed, conf[:, :k]), conf[:, k:]], dim=1)
    top_conf, idx = conf.topk(k, dim=1)
    return dataclasses.replace(
        state,
        feature=_gather(feature.detach(), idx),
        anchor=_gather(anchor.detach(), idx),
        confidence=top_conf,
        track_ids=_gather(track_ids, idx),
        next_id=next_id,
        valid=torch.ones_like(state.valid),
        motion_query=None if motion_query is None else _gather(motion_query.detach(), idx),
        motion_traj=None if motion_traj is None else _gather(motion_traj.detach(), idx),
        cls=_gather(cls.detach(), idx),
        evidence=None if evidence is None else _gather(evidence.detach(), idx),
        source=idx,
        gt_ids=None,
    )


def update_evidence(state: TemporalState, obs_cls: Tensor, dt: Tensor, threshold: float) -> Tensor:
    """``(B, N, 3)`` observation evidence of every posterior slot after this frame.

    Per slot: the peak confidence of its own observation-decoder slot over the instance's life, the
    seconds since that confidence last reached ``threshold``, and the number of frames it did. The
    K propagated slots (the first K) continue their cached evidence; fresh slots start from zero.
    An actor that was seen for several frames and is now hidden has a high peak and a growing
    age; a false positive that the temporal path carries has a low peak or few supported frames.
    """
    conf = obs_cls.detach().sigmoid().max(dim=-1).values
    b, n = conf.shape
    prev = conf.new_zeros(b, n, 3)
    if state.evidence is not None:
        k = state.evidence.shape[1]
        prev[:, :k] = torch.where(
            state.valid[:, None, None], state.evidence, torch.zeros_like(state.evidence)
        )
    supported = conf >= threshold
    peak = torch.maximum(prev[..., 0], conf)
    age = torch.where(supported, torch.zeros_like(conf), prev[..., 1] + dt[:, None])
    return torch.stack([peak, age, prev[..., 2] + supported.to(conf.dtype)], dim=-1)


def with_assignment(state: TemporalState, posterior_gt_ids: Tensor | None) -> TemporalState:
    """The state with each cached instance's GT track id: ``posterior_gt_ids (B, N)`` is the id each
    posterior slot was assigned to by the loss (-1: unassigned); None leaves the state as it is."""
    if posterior_gt_ids is None or state.source is None:
        return state
    return dataclasses.replace(state, gt_ids=posterior_gt_ids.detach().gather(1, state.source))
