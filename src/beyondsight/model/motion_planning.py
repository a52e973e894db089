"""Motion prediction and planning head (SparseDrive ``MotionPlanningHead``), without map cross-attention.

Queries: every posterior instance plus one ego query (SparseDrive's ego feature encoder on the
coarsest map of the front camera, or of the BEV; the ego anchor moves at the last predicted ego
velocity). Op order, declarative as SparseDrive:
``[temp_gnn, gnn, norm, ffn, norm] x 3 + [refine]`` (paper supplementary: no cross-attention to map
features). ``temp_gnn``: each query attends over its own InstanceQueue history — its entries in the
last 4 frames' posterior slots, found by track id, anchors ego-motion compensated — plus itself. ``gnn``: agent-agent and
ego-agent attention, keys = the top-50 agents by confidence and the ego.

Refine: mode queries come from k-means mode anchors (motion: class x 6 modes x 12 steps in the agent
frame, rotated by the agent's yaw; plan: 3 commands x 6 modes x 6 steps), embedded from the sine
encoding of their end point and added to the agent / ego query. Outputs per mode: a score and
per-step displacements, cumulated into positions (agents: relative to their centre, ego-frame
axes; plan: ego-frame positions, or with ``plan_from_odometry`` offsets from the constant-velocity
plan of the odometry); an ego-status head regresses (vx, vy, ax, ay, yaw_rate, speed).

At inference plan modes are rescored collision-aware (`rescore_plans`): a mode whose ego box,
at any step, contains an agent's top-1 forecast is ranked below all collision-free modes.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor, nn

from beyondsight.core.classes import DETECTION_NAMES, TOLERANCE_GROUP
from beyondsight.core.constants import EGO_HEIGHT, EGO_LENGTH, EGO_WIDTH, KEYFRAME_INTERVAL_S
from beyondsight.model.anchors import COS_YAW, SIN_YAW, STATE_DIMS, VX, VY, X, Y, linear_relu_ln
from beyondsight.model.config import ModelConfig
from beyondsight.model.detection import AsymmetricFFN, DecoupledAttention
from beyondsight.model.instance_bank import TemporalState

MOTION_OPS: tuple[str, ...] = ("temp_gnn", "gnn", "norm", "ffn", "norm")
#: typical speeds (m/s) of the default (data-free) motion anchors per tolerance group.
_GROUP_SPEED = {"vehicle": 8.0, "cyclist": 4.0, "pedestrian": 1.4, "static": 0.0}
_COLLISION_PENALTY = 1e4


def sine_embed(pos: Tensor, dims: int, temperature: float = 10000.0) -> Tensor:
    """DAB-DETR style sine embedding ``(..., dims)`` of 2D positions ``(..., 2)`` (SparseDrive's
    ``gen_sineembed_for_position``, applied to metres)."""
    half = dims // 2
    dim_t = temperature ** (2 * (torch.arange(half, device=pos.device) // 2) / half)
    out = []
    for i in (1, 0):  # y then x, as SparseDrive
        p = pos[..., i, None] * (2 * math.pi) / dim_t
        out.append(torch.stack([p[..., 0::2].sin(), p[..., 1::2].cos()], dim=-1).flatten(-2))
    return torch.cat(out, dim=-1)


def unicycle(speed: Tensor, yaw_rate: Tensor, steps: int, dt: float = KEYFRAME_INTERVAL_S) -> Tensor:
    """Positions ``(..., steps, 2)`` of constant speed / yaw-rate motion from the origin, heading +x."""
    t = torch.arange(1, steps + 1, dtype=torch.float32) * dt
    yaw = yaw_rate[..., None] * t
    w = yaw_rate[..., None]
    safe = torch.where(w.abs() > 1e-6, w, torch.ones_like(w))
    x = torch.where(w.abs() > 1e-6, speed[..., None] * yaw.sin() / safe, speed[..., None] * t)
    y = torch.where(w.abs() > 1e-6, speed[..., None] * (1 - yaw.cos()) / safe, torch.zeros_like(t))
    return torch.stack([x, y], dim=-1)


def constant_velocity_plan(velocity: Tensor, steps: int, dt: float = KEYFRAME_INTERVAL_S) -> Tensor:
    """Ego-frame positions ``(B, steps, 2)`` at ``velocity (B, 2)`` m/s, one keyframe interval apart."""
    t = torch.arange(1, steps + 1, dtype=velocity.dtype, device=velocity.device) * dt
    return velocity[:, None, :] * t[None, :, None]


def default_motion_anchors(num_modes: int, steps: int) -> Tensor:
    """``(C, M, T, 2)`` data-free motion anchors: stop, slow, cruise, left, right, fast per class."""
    speeds, rates = [], []
    for name in DETECTION_NAMES:
        v = _GROUP_SPEED[TOLERANCE_GROUP[name]]
        base = [(0.0, 0.0), (0.5 * v, 0.0), (v, 0.0), (v, 0.15), (v, -0.15), (1.5 * v, 0.0)]
        pairs = [base[m % len(base)] for m in range(num_modes)]
        speeds.append([p[0] for p in pairs])
        rates.append([p[1] for p in pairs])
    return unicycle(torch.tensor(speeds), torch.tensor(rates), steps)


def default_plan_anchors(num_commands: int, num_modes: int, steps: int) -> Tensor:
    """``(3, M, T, 2)`` data-free plan anchors: right / left turns and straight at M speeds."""
    speeds = torch.linspace(1.0, 12.0, num_modes)
    rates = torch.tensor([-0.3, 0.3, 0.0])[:num_commands]
    return unicycle(speeds[None].expand(num_commands, -1), rates[:, None].expand(-1, num_modes), steps)


def compensate_queue(state: TemporalState, prev_to_cur: Tensor) -> TemporalState:
    """Queue anchors of past frames moved into the current ego frame (no velocity: past positions)."""
    rot, trans = prev_to_cur[:, None, :3, :3], prev_to_cur[:, None, :3, 3]
    a = state.queue_anchor
    center = torch.einsum("bqij,bqkj->bqki", rot, a[..., :3]) + trans[:, :, None]
    yaw = torch.einsum(
        "bqij,bqkj->bqki", rot[..., :2, :2], torch.stack([a[..., COS_YAW], a[..., SIN_YAW]], -1)
    )
    vel = torch.einsum("bqij,bqkj->bqki", rot, a[..., 8:11])
    new = torch.cat([center, a[..., 3:6], yaw[..., 1:2], yaw[..., 0:1], vel], dim=-1)
    return dataclasses.replace(state, queue_anchor=new)


def push_queue(
    state: TemporalState,
    feature: Tensor,
    anchor: Tensor,
    track_ids: Tensor,
    ego_feature: Tensor,
    ego_status: Tensor | None = None,
) -> TemporalState:
    """The state with this frame's N posterior slots (``feature (B, N, D)``, ``anchor``, ``track_ids``)
    and ``ego_feature (B, D)`` appended as the newest queue frame (the oldest dropped), and the
    predicted ``ego_status (B, 6)`` kept for the next frame's ego anchor."""

    def roll(q: Tensor, new: Tensor) -> Tensor:
        return torch.cat([q[:, 1:], new[:, None]], dim=1)

    return dataclasses.replace(
        state,
        queue_feature=roll(state.queue_feature, feature.detach()),
        queue_anchor=roll(state.queue_anchor, anchor.detach()),
        queue_ids=roll(state.queue_ids, track_ids),
        queue_valid=roll(state.queue_valid, torch.ones_like(state.valid)),
        ego_queue=roll(state.ego_queue, ego_feature.detach()),
        ego_status=state.ego_status if ego_status is None else ego_status.detach(),
    )


def queue_history(state: TemporalState, track_ids: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """History of the current slots by track id: features ``(B, N, Q, D)``, anchors ``(B, N, Q, 11)``
    and ``missing (B, N, Q)`` (True where that frame has no entry of the id)."""
    d = state.queue_feature.shape[-1]
    same = (track_ids[:, None, :, None] == state.queue_ids[:, :, None, :]) & (
        track_ids[:, None, :, None] >= 0
    )
    same = same & state.queue_valid[:, :, None, None]  # (B, Q, N, K)
    found = same.any(dim=-1)
    idx = same.float().argmax(dim=-1)  # (B, Q, N)
    feat = state.queue_feature.gather(2, idx[..., None].expand(-1, -1, -1, d))
    anc = state.queue_anchor.gather(2, idx[..., None].expand(-1, -1, -1, STATE_DIMS))
    return feat.transpose(1, 2), anc.transpose(1, 2), ~found.transpose(1, 2)


class MotionPlanningHead(nn.Module):
    """Motion forecasting for every posterior instance and planning for the ego (see module doc)."""

    def __init__(self, cfg: ModelConfig, feature_dims: int) -> None:
        super().__init__()
        d = cfg.embed_dims
        self.cfg = cfg
        self.ops = MOTION_OPS * cfg.num_motion_blocks
        layers: list[nn.Module] = []
        for op in self.ops:
            if op in ("temp_gnn", "gnn"):
                layers.append(DecoupledAttention(d, cfg.num_heads, cfg.dropout))
            elif op == "norm":
                layers.append(nn.LayerNorm(d))
            else:
                layers.append(AsymmetricFFN(d, d, 2 * d, cfg.dropout))
        self.layers = nn.ModuleList(layers)
        self.register_buffer("motion_anchor", default_motion_anchors(cfg.fut_mode, cfg.fut_ts))
        self.register_buffer(
            "plan_anchor", default_plan_anchors(cfg.num_commands, cfg.ego_fut_mode, cfg.ego_fut_ts)
        )
        self.motion_anchor_encoder = nn.Sequential(*linear_relu_ln(d, 1, 1), nn.Linear(d, d))
        self.plan_anchor_encoder = nn.Sequential(*linear_relu_ln(d, 1, 1), nn.Linear(d, d))
        # SparseDrive's ego feature encoder: two 3x3 convs (the second strided), BN, ReLU, global pool
        self.ego_encoder = nn.Sequential(
            nn.Conv2d(feature_dims, d, 3, 1, 1, bias=False),
            nn.BatchNorm2d(d),
            nn.Conv2d(d, d, 3, 2, 1, bias=False),
            nn.BatchNorm2d(d),
            nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(1),
        )
        ego_anchor = torch.zeros(STATE_DIMS)
        ego_anchor[3:6] = torch.tensor([EGO_WIDTH, EGO_LENGTH, EGO_HEIGHT]).log()
        ego_anchor[COS_YAW] = 1.0
        self.register_buffer("ego_anchor", ego_anchor)
        self.motion_cls = nn.Sequential(*linear_relu_ln(d, 1, 2), nn.Linear(d, 1))
        self.motion_reg = nn.Sequential(*linear_relu_ln(d, 2, 1), nn.Linear(d, cfg.fut_ts * 2))
        self.plan_cls = nn.Sequential(*linear_relu_ln(d, 1, 2), nn.Linear(d, 1))
        self.plan_reg = nn.Sequential(*linear_relu_ln(d, 2, 1), nn.Linear(d, cfg.ego_fut_ts * 2))
        self.status = nn.Sequential(*linear_relu_ln(d, 1, 2), nn.Linear(d, 6))

    def ego_query(self, feature_map: Tensor) -> Tensor:
        """The ego feature ``(B, D)`` before the decoder, from a ``(B, C, H, W)`` map (SparseDrive: the
        front camera's coarsest level; here also the coarsest BEV level)."""
        return self.ego_encoder(feature_map).flatten(1)

    def forward(
        self,
        feature: Tensor,
        anchor: Tensor,
        cls: Tensor,
        track_ids: Tensor,
        ego_feature: Tensor,
        state: TemporalState,
        anchor_encoder: nn.Module,
        ego_velocity: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Motion/plan predictions (see `batch.Outputs`) plus ``ego_feature (B, D)`` after the decoder,
        ``top_query (B, N, D)`` and ``top_traj (B, N, T, 2)`` (top mode, ego-frame positions).
        ``ego_velocity (B, 2)``: the ego anchor's velocity (odometry); None: SparseDrive's rule."""
        cfg = self.cfg
        b, n, d = feature.shape
        # the ego anchor moves at the last predicted ego velocity (SparseDrive: prev_ego_status)
        ego_anchor = self.ego_anchor.expand(b, 1, -1).clone()
        ego_anchor[:, 0, VX : VY + 1] = state.ego_status[:, :2] if ego_velocity is None else ego_velocity
        embed = anchor_encoder(torch.cat([anchor, ego_anchor], dim=1))
        x = torch.cat([feature, ego_feature[:, None]], dim=1)
        # InstanceQueue history (+ the query itself, so no row is fully masked)
        hist_f, hist_a, missing = queue_history(state, track_ids)
        ego_hist = state.ego_queue[:, None]
        ego_missing = ~state.queue_valid[:, None]
        hist_f = torch.cat([hist_f, ego_hist], dim=1)
        hist_e = torch.cat(
            [anchor_encoder(hist_a), anchor_encoder(ego_anchor)[:, :, None].expand_as(ego_hist)], 1
        )
        missing = torch.cat([missing, ego_missing], dim=1)
        conf = cls.detach().max(dim=-1).values
        top = conf.topk(min(cfg.num_det_keys, n), dim=1).indices
        for op, layer in zip(self.ops, self.layers, strict=True):
            if op == "temp_gnn":
                keys = torch.cat([hist_f, x[:, :, None]], dim=2).flatten(0, 1)
                key_pos = torch.cat([hist_e, embed[:, :, None]], dim=2).flatten(0, 1)
                pad = torch.cat([missing, missing.new_zeros(b, n + 1, 1)], dim=2).flatten(0, 1)
                q = x.reshape(b * (n + 1), 1, d)
                x = layer(q, embed.reshape(b * (n + 1), 1, d), keys, key_pos, key_padding_mask=pad)
                x = x.view(b, n + 1, d)
            elif op == "gnn":
                gather = top[..., None].expand(-1, -1, d)
                key = torch.cat([x[:, :n].gather(1, gather), x[:, n:]], dim=1)
                key_pos = torch.cat([embed[:, :n].gather(1, gather), embed[:, n:]], dim=1)
                x = layer(x, embed, key, key_pos)
            else:
                x = layer(x)
        # mode queries
        labels = cls.detach().argmax(dim=-1)
        m_anchor = self.motion_anchor[labels]  # (B, N, M, T, 2) agent frame
        s, c = anchor[..., SIN_YAW].detach(), anchor[..., COS_YAW].detach()
        norm = torch.sqrt(s**2 + c**2).clamp_min(1e-6)
        s, c = (s / norm)[..., None, None], (c / norm)[..., None, None]
        ex, ey = m_anchor[..., 0], m_anchor[..., 1]
        m_anchor = torch.stack([c * ex - s * ey, s * ex + c * ey], dim=-1)
        motion_mode = self.motion_anchor_encoder(sine_embed(m_anchor[..., -1, :], d))
        plan_mode = self.plan_anchor_encoder(sine_embed(self.plan_anchor[..., -1, :], d)).flatten(0, 1)
        agent = (x + embed)[:, :n]
        ego = (x + embed)[:, n]
        motion_query = motion_mode + agent[:, :, None]
        plan_query = plan_mode[None] + ego[:, None]
        motion_cls = self.motion_cls(motion_query).squeeze(-1)
        motion_reg = self.motion_reg(motion_query).view(b, n, cfg.fut_mode, cfg.fut_ts, 2).cumsum(dim=-2)
        plan_cls = self.plan_cls(plan_query).view(b, cfg.num_commands, cfg.ego_fut_mode)
        plan_reg = self.plan_reg(plan_query).view(b, cfg.num_commands, cfg.ego_fut_mode, cfg.ego_fut_ts, 2)
        plan = plan_reg.cumsum(dim=-2)
        if cfg.plan_from_odometry:
            if ego_velocity is None:
                raise ValueError("plan_from_odometry needs the ego odometry (ego_velocity)")
            plan = plan + constant_velocity_plan(ego_velocity, cfg.ego_fut_ts)[:, None, None]
        best = motion_cls.argmax(dim=-1)
        top_query = motion_query.gather(2, best[..., None, None].expand(-1, -1, 1, d)).squeeze(2)
        top_rel = motion_reg.gather(2, best[..., None, None, None].expand(-1, -1, 1, cfg.fut_ts, 2)).squeeze(
            2
        )
        return {
            "motion_cls": motion_cls,
            "motion_reg": motion_reg,
            "plan_cls": plan_cls,
            "plan_reg": plan,
            "ego_status": self.status(ego),
            "ego_feature": x[:, n],
            "top_query": top_query,
            "top_traj": top_rel + anchor[:, :, None, X : Y + 1],
        }


def rescore_plans(
    plan: Tensor, plan_scores: Tensor, agent_trajs: Tensor, agent_boxes: Tensor, agent_mask: Tensor
) -> Tensor:
    """Collision-aware plan scores ``(M,)`` of one sample.

    ``plan (M, T, 2)`` ego-frame positions, ``plan_scores (M,)``; ``agent_trajs (K, T_a, 2)`` top-1
    forecasts (ego-frame positions at the same 0.5 s steps), ``agent_boxes (K, 9)``, ``agent_mask (K,)``
    which agents count. A mode collides when at some step an agent centre lies within the ego box
    (4.084 x 1.85 m, heading from the plan's direction) grown by the agent's half width.
    """
    t = min(plan.shape[1], agent_trajs.shape[1])
    if t == 0 or not bool(agent_mask.any()):
        return plan_scores
    trajs, boxes = agent_trajs[agent_mask, :t], agent_boxes[agent_mask]
    path = torch.cat([plan.new_zeros(plan.shape[0], 1, 2), plan[:, :t]], dim=1)
    heading = path[:, 1:] - path[:, :-1]
    yaw = torch.atan2(heading[..., 1], heading[..., 0])  # (M, t)
    rel = trajs[None] - plan[:, None, :t]  # (M, K, t, 2)
    c, s = yaw.cos()[:, None], yaw.sin()[:, None]
    lx = c * rel[..., 0] + s * rel[..., 1]
    ly = -s * rel[..., 0] + c * rel[..., 1]
    margin = (boxes[:, 3] * 0.5)[None, :, None]
    hit = (lx.abs() < EGO_LENGTH * 0.5 + margin) & (ly.abs() < EGO_WIDTH * 0.5 + margin)
    collides = hit.flatten(1).any(dim=1)
    return plan_scores - _COLLISION_PENALTY * collides.to(plan_scores.dtype)
