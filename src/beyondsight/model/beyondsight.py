"""BeyondSight assembled on a SparseDrive-style sparse-query stack; the ablation switches.

One frame (paper Sec. 4, Eqs. for q^prior, q^obs, q^post):

1. encode the sensors (LiDAR BEV or 6 cameras) into multi-scale maps F_t;
2. propagate the previous posterior: the Temporal Prior Decoder (``temporal_prior``) — query-only,
   motion-conditioned — or, for SparseDrive, the instance bank's constant-velocity cache;
3. the Observation Decoder (SparseDrive's detection decoder) runs on fresh anchors and, from its
   second layer on, on the K propagated instances plus the top N - K fresh ones;
4. the Posterior Fusion Decoder (``posterior_fusion``) keeps, per propagated actor, the more
   confident of prior and observation, refines, and predicts observability
   (``observability_head``); otherwise the last observation layer is the posterior;
5. track ids, motion forecasts and the plan from the posterior; the posterior's top K (with their
   top-mode motion) become the next `TemporalState`.

``unobs_supervision`` extends the motion loss to unobservable actors (L'_motion). All four switches
off is the SparseDrive baseline: no prior, no fusion, observable-only supervision. See `batch.py`
for the interface contract.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from beyondsight.core.constants import KEYFRAME_INTERVAL_S
from beyondsight.model.anchors import AnchorEncoder, decode_boxes, grid_anchors
from beyondsight.model.batch import Batch, DetOutput, Outputs
from beyondsight.model.config import ModelConfig
from beyondsight.model.detection import ObservationDecoder
from beyondsight.model.encoders import BEVEncoder, CameraEncoder, visibility_channels
from beyondsight.model.fusion import PosteriorFusionDecoder
from beyondsight.model.instance_bank import (
    Propagated,
    TemporalState,
    assign_track_ids,
    cache_instances,
    hand_over_track_ids,
    prepare_state,
    propagate_constant_velocity,
    update_evidence,
)
from beyondsight.model.losses import (
    Targets,
    assigned_track_ids,
    detection_loss,
    match,
    motion_loss,
    observability_loss,
    planning_loss,
    select_targets,
    tolerance_slack,
)
from beyondsight.model.motion_planning import (
    MotionPlanningHead,
    compensate_queue,
    push_queue,
    rescore_plans,
)
from beyondsight.model.nms import circle_nms
from beyondsight.model.prior import TemporalPriorDecoder
from beyondsight.model.sampling import FeatureSet

#: default anchor box size (w, l, h) before k-means anchors are set: a car.
_DEFAULT_ANCHOR_SIZE = (1.9, 4.6, 1.7)


class BeyondSightModel(nn.Module):
    """The BeyondSight model (or its SparseDrive baseline, all switches off); see module doc."""

    def __init__(self, cfg: ModelConfig, backbone: nn.Module | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dims
        if cfg.input == "lidar":
            assert cfg.bev is not None
            self.encoder: nn.Module = BEVEncoder(cfg.bev, d)
            num_levels, num_views, feature_dims = len(cfg.bev.channels), 1, d
        else:
            assert cfg.camera is not None
            self.encoder = CameraEncoder(cfg.camera, backbone)
            num_levels, num_views = len(cfg.camera.strides), cfg.camera.num_cams
            feature_dims = cfg.camera.fpn_channels
            if feature_dims != d:
                raise ValueError("camera fpn_channels must equal embed_dims")
        self.anchor = nn.Parameter(grid_anchors(cfg.num_anchors, cfg.point_cloud_range, _DEFAULT_ANCHOR_SIZE))
        self.instance_feature = nn.Parameter(torch.zeros(cfg.num_anchors, d))
        self.anchor_encoder = AnchorEncoder(d)
        self.obs_decoder = ObservationDecoder(cfg, num_levels, num_views)
        self.prior = TemporalPriorDecoder(cfg) if cfg.temporal_prior else None
        self.fusion = PosteriorFusionDecoder(cfg) if cfg.posterior_fusion else None
        self.motion = MotionPlanningHead(cfg, feature_dims)

    # ------------------------------------------------------------------ setup
    @torch.no_grad()
    def set_anchors(
        self, detection: Tensor | None = None, motion: Tensor | None = None, plan: Tensor | None = None
    ) -> None:
        """Replace the data-free anchors by k-means ones from training GT, as SparseDrive.

        ``detection (N, 11)``: `anchors.kmeans_anchors`; ``motion (C, 6, 12, 2)``: per class,
        `anchors.kmeans_trajectories` of `anchors.to_agent_frame` futures; ``plan (3, 6, 6, 2)``: per
        command, `anchors.kmeans_trajectories` of ego futures (ego frame).
        """
        if detection is not None:
            self.anchor.copy_(detection.to(self.anchor))
        if motion is not None:
            self.motion.motion_anchor.copy_(motion.to(self.motion.motion_anchor))
        if plan is not None:
            self.motion.plan_anchor.copy_(plan.to(self.motion.plan_anchor))

    def initial_state(self, batch_size: int) -> TemporalState:
        """An empty temporal state (what ``forward(batch, None)`` starts from)."""
        cfg = self.cfg
        device = self.anchor.device
        return TemporalState.empty(
            batch_size, cfg.num_temp_instances, cfg.embed_dims, cfg.queue_length, device, cfg.num_anchors
        )

    # ---------------------------------------------------------------- forward
    def features(self, batch: Batch) -> FeatureSet:
        """The sensor features F_t of the batch."""
        if self.cfg.input == "lidar":
            if batch.points is None:
                raise ValueError("this model needs batch.points (LiDAR)")
            assert self.cfg.bev is not None
            raster = self.encoder.rasterize(batch.points, batch.sensor_origin)
            return FeatureSet(
                "bev",
                self.encoder.from_raster(raster),
                point_cloud_range=self.cfg.bev.point_cloud_range,
                visibility=raster[:, visibility_channels(self.cfg.bev)] if self.cfg.bev.visibility else None,
            )
        if batch.images is None or batch.lidar2img is None:
            raise ValueError("this model needs batch.images and batch.lidar2img")
        assert self.cfg.camera is not None
        return FeatureSet(
            "camera",
            self.encoder(batch.images),
            lidar2img=batch.lidar2img,
            image_size=self.cfg.camera.image_size,
        )

    @staticmethod
    def _ego_map(feats: FeatureSet) -> Tensor:
        """``(B, C, H, W)`` context of the ego query: the coarsest map (the front camera's for cameras)."""
        last = feats.maps[-1]
        return last if feats.kind == "bev" else last[:, 0]

    def forward(
        self, batch: Batch, state: TemporalState | None = None, stage: int = 2
    ) -> tuple[Outputs, TemporalState]:
        """One time step; ``stage=1`` skips the motion/planning head. See `batch.py`."""
        cfg = self.cfg
        b = batch.batch_size
        state = prepare_state(
            state,
            batch.scene_start,
            batch.dt,
            cfg.max_time_interval,
            cfg.num_temp_instances,
            cfg.embed_dims,
            cfg.queue_length,
            cfg.num_anchors,
        )
        state = compensate_queue(state, batch.prev_to_cur)
        valid = state.valid
        dt = torch.where(valid & (batch.dt > 0), batch.dt, torch.full_like(batch.dt, KEYFRAME_INTERVAL_S))
        feats = self.features(batch)

        prior: DetOutput | None = None
        propagated: Propagated | None = None
        if self.prior is not None:
            # runs even without history (its loss is masked by prior_valid), so that every parameter is
            # used in every step of a stage-2 run (DDP)
            prior = self.prior(state, batch.prev_to_cur, dt, self.anchor_encoder)
            propagated = Propagated(prior.feature, prior.anchor, valid)
        elif bool(valid.any()):
            propagated = propagate_constant_velocity(state, batch.prev_to_cur, dt)

        fresh_f = self.instance_feature[None].expand(b, -1, -1)
        fresh_a = self.anchor[None].expand(b, -1, -1)
        obs_layers = self.obs_decoder(feats, fresh_f, fresh_a, self.anchor_encoder, dt, propagated)

        fusion = obs_logit = None
        posterior = obs_layers[-1]
        if self.fusion is not None:
            fusion, obs_logit, _ = self.fusion(prior, posterior, valid, self.anchor_encoder, dt, feats)
            posterior = fusion

        conf = posterior.cls.detach().max(dim=-1).values.sigmoid()
        track_ids, next_id = assign_track_ids(conf, state, cfg.tracking_threshold)
        if cfg.track_handover and not self.training and cfg.decode_nms_radius is not None:
            track_ids = hand_over_track_ids(
                posterior.anchor[..., :2].detach(),
                conf,
                posterior.cls.detach().argmax(dim=-1),
                track_ids,
                cfg.num_temp_instances,
                conf.new_tensor(cfg.decode_nms_radius),
                cfg.tracking_threshold,
            )
        evidence = (
            update_evidence(state, obs_layers[-1].cls, dt, cfg.tracking_threshold)
            if cfg.prior_evidence
            else None
        )

        ego_feature = self.motion.ego_query(self._ego_map(feats))
        motion: dict[str, Tensor] = {}
        if stage >= 2:
            # odometry: the ego's own displacement over the last frame, which the temporal warp uses
            odometry = (
                torch.where(
                    valid[:, None], -batch.prev_to_cur[:, :2, 3] / dt[:, None], torch.zeros_like(dt)[:, None]
                )
                if cfg.ego_odometry
                else None
            )
            motion = self.motion(
                posterior.feature,
                posterior.anchor,
                posterior.cls,
                track_ids,
                ego_feature,
                state,
                self.anchor_encoder,
                ego_velocity=odometry,
            )
            ego_feature = motion["ego_feature"]
        new_state = cache_instances(
            state,
            posterior.feature,
            posterior.anchor,
            posterior.cls,
            track_ids,
            next_id,
            cfg.confidence_decay,
            motion_query=motion.get("top_query"),
            motion_traj=motion.get("top_traj"),
            evidence=evidence,
        )
        new_state = push_queue(
            new_state, posterior.feature, posterior.anchor, track_ids, ego_feature, motion.get("ego_status")
        ).detach()
        outputs = Outputs(
            obs_layers=obs_layers,
            posterior=posterior,
            track_ids=track_ids,
            command=batch.command,
            prior=prior,
            prior_valid=valid if prior is not None else None,
            fusion=fusion,
            observability=obs_logit,
            motion_cls=motion.get("motion_cls"),
            motion_reg=motion.get("motion_reg"),
            plan_cls=motion.get("plan_cls"),
            plan_reg=motion.get("plan_reg"),
            ego_status=motion.get("ego_status"),
            prev_gt_ids=None if state.gt_ids is None else torch.where(valid[:, None], state.gt_ids, -1),
        )
        return outputs, new_state

    # ------------------------------------------------------------------- loss
    def loss(self, outputs: Outputs, batch: Batch, stage: int) -> dict[str, Tensor]:
        """The paper's objective (see `losses.py`); ``"total"`` is the sum of every other entry."""
        if not batch.has_targets:
            raise ValueError("loss needs batch.gt_boxes and batch.gt_labels")
        assert batch.gt_boxes is not None and batch.gt_labels is not None
        cfg, lc = self.cfg, self.cfg.loss
        ids, prev = batch.gt_track_ids, outputs.prev_gt_ids
        slack = None
        if lc.hidden_centerness == "tolerance":
            if batch.gt_unobs_state is None:
                raise ValueError("loss.hidden_centerness='tolerance' needs batch.gt_unobs_state")
            coef = torch.tensor(lc.tolerance_coefficients())
            slack = [
                tolerance_slack(u, lab, coef)
                for u, lab in zip(batch.gt_unobs_state, batch.gt_labels, strict=True)
            ]
        g_obs = select_targets(batch.gt_boxes, batch.gt_labels, batch.gt_observable, True, ids, slack)
        g_all = select_targets(batch.gt_boxes, batch.gt_labels, batch.gt_observable, False, ids, slack)
        losses: dict[str, Tensor] = {}

        def add(prefix: str, terms: dict[str, Tensor]) -> None:
            for k, v in terms.items():
                key = f"{prefix}_{k}"
                losses[key] = losses[key] + v if key in losses else v

        obs_matches: list[tuple[Tensor, Tensor]] = []
        for layer in outputs.obs_layers:
            obs_matches = match(layer, g_obs, lc)  # G_obs: nothing unobservable to carry
            add("obs", detection_loss(layer, g_obs, obs_matches, lc))
        if outputs.prior is not None:
            pv = outputs.prior_valid
            assert pv is not None
            g_prior = [
                t if bool(v) else t.subset(t.index.new_zeros(0)) for t, v in zip(g_all, pv, strict=True)
            ]
            prior_matches = match(outputs.prior, g_prior, lc, prev)  # no history: nothing to match
            add("prior", detection_loss(outputs.prior, g_prior, prior_matches, lc, pv))
        fusion_matches: list[tuple[Tensor, Tensor]] | None = None
        if outputs.fusion is not None:
            fusion_matches = match(outputs.fusion, g_all, lc, prev)
            add("fusion", detection_loss(outputs.fusion, g_all, fusion_matches, lc))
            if outputs.observability is not None:
                losses["observability"] = observability_loss(
                    outputs.observability, g_all, fusion_matches, lc.obs_weight
                )
        # which GT track each posterior slot stands for: the next frame's track-consistent assignment
        post_targets, post_matches = (
            (g_all, fusion_matches) if fusion_matches is not None else (g_obs, obs_matches)
        )
        outputs.posterior_gt_ids = assigned_track_ids(
            outputs.posterior, post_targets, post_matches, prev if fusion_matches is not None else None
        )
        if stage >= 2:
            if outputs.motion_cls is None or outputs.motion_reg is None:
                raise ValueError("stage 2 needs outputs of forward(..., stage=2)")
            if batch.gt_future is None or batch.gt_future_mask is None:
                raise ValueError("stage 2 needs batch.gt_future and batch.gt_future_mask")
            # motion targets follow the posterior's assignment (SparseDrive: the last layer's)
            targets: list[Targets] = g_all
            if fusion_matches is not None:
                matches = (
                    fusion_matches
                    if cfg.unobs_supervision
                    else _restrict_to_observable(fusion_matches, g_all)
                )
            elif cfg.unobs_supervision:
                matches = match(outputs.posterior, g_all, lc, prev)
            else:
                matches, targets = obs_matches, g_obs
            losses.update(
                motion_loss(
                    outputs.motion_cls,
                    outputs.motion_reg,
                    targets,
                    matches,
                    batch.gt_future,
                    batch.gt_future_mask,
                    lc,
                )
            )
            assert (
                outputs.plan_cls is not None
                and outputs.plan_reg is not None
                and outputs.ego_status is not None
            )
            if batch.ego_future is None or batch.ego_future_mask is None:
                raise ValueError("stage 2 needs batch.ego_future and batch.ego_future_mask")
            losses.update(
                planning_loss(
                    outputs.plan_cls,
                    outputs.plan_reg,
                    outputs.ego_status,
                    batch.command,
                    batch.ego_future,
                    batch.ego_future_mask,
                    batch.ego_status,
                    lc,
                )
            )
        losses["total"] = torch.stack(list(losses.values())).sum()
        return losses

    # ----------------------------------------------------------------- decode
    @torch.no_grad()
    def decode(self, outputs: Outputs) -> list[dict[str, Tensor]]:
        """Per sample: top ``num_decode`` posterior boxes, score = cls x sigmoid(centerness) (cls alone for a
        box called hidden under ``hidden_score_without_centerness``); see `batch.py`.

        A box is a slot under its best class, or with ``decode_per_class`` a (slot, class) pair, so
        that a slot may be output under a second class it might be (Sparse4D's decoder without
        track ids); only a slot's best class keeps its track id. With ``decode_nms_radius`` the
        detections are the top ``num_decode`` survivors of circle NMS (`nms.py`); the plan is still
        rescored against the plain top ``num_decode``, as SparseDrive's.
        """
        cfg = self.cfg
        post = outputs.posterior
        b, n, c = post.cls.shape
        prob = post.cls.sigmoid()
        best, label = prob.max(dim=-1)
        quality = torch.ones_like(best)
        if post.quality is not None:
            quality = post.quality[..., 0].sigmoid()
            if cfg.hidden_score_without_centerness:  # the config ensures the observability head
                quality = quality.masked_fill(outputs.observability < 0, 1.0)
        if cfg.decode_per_class:  # candidates (slot, class), ordered slot-major
            score = (prob * quality[..., None]).flatten(1)
            slot = torch.arange(n, device=prob.device).repeat_interleave(c).expand(b, -1)
            label_of = torch.arange(c, device=prob.device).repeat(n).expand(b, -1)
            primary = label_of == label.repeat_interleave(c, dim=1)
        else:
            score, label_of = best * quality, label
            slot = torch.arange(n, device=prob.device).expand(b, -1)
            primary = torch.ones_like(label, dtype=torch.bool)
        k = min(cfg.num_decode, score.shape[1])
        radius = None if cfg.decode_nms_radius is None else score.new_tensor(cfg.decode_nms_radius)
        results = []
        for i in range(b):
            cand = Candidates(slot[i], score[i], label_of[i], primary[i])
            res = self._detections(outputs, i, cand.take(score[i].topk(k).indices))
            if outputs.plan_reg is not None and outputs.plan_cls is not None:
                cmd = int(outputs.command[i])
                plans, plan_scores = outputs.plan_reg[i, cmd], outputs.plan_cls[i, cmd]
                if "top_traj" in res:
                    mask = res["scores"] >= cfg.collision_score_threshold
                    plan_scores = rescore_plans(plans, plan_scores, res["top_traj"], res["boxes"], mask)
                if cfg.plan_mode_average:
                    res["plan"] = (plan_scores.softmax(0)[:, None, None] * plans).sum(0)
                else:
                    res["plan"] = plans[plan_scores.argmax()]
            if radius is not None:
                # NMS over the best n candidates in slot order (all slots when one box per slot)
                pool = cand.take(score[i].topk(n).indices.sort().values)
                xy = post.anchor[i, pool.slot, :2]
                survivors, ids = circle_nms(
                    xy, pool.score, pool.label, radius, pool.track_ids(outputs.track_ids[i])
                )
                ranked = torch.where(survivors, pool.score, torch.full_like(pool.score, -1.0))
                ns, nidx = ranked.topk(min(k, n))
                kept = nidx[ns >= 0]
                res.update(self._detections(outputs, i, pool.take(kept)))
                assert ids is not None
                res["track_ids"] = ids[kept]
            res.pop("top_traj", None)
            results.append({key: v.cpu() for key, v in res.items()})
        return results

    @staticmethod
    def _detections(outputs: Outputs, i: int, cand: Candidates) -> dict[str, Tensor]:
        """Sample ``i``'s decoded detections ``cand`` (on the model's device)."""
        boxes = decode_boxes(outputs.posterior.anchor[i, cand.slot])
        obs = (
            outputs.observability[i, cand.slot].sigmoid()
            if outputs.observability is not None
            else torch.ones_like(cand.score)
        )
        res = {"boxes": boxes, "scores": cand.score, "labels": cand.label, "track_ids": cand.track_ids(outputs.track_ids[i]),
               "observability": obs}  # fmt: skip
        if outputs.motion_reg is not None and outputs.motion_cls is not None:
            trajs = outputs.motion_reg[i, cand.slot] + boxes[:, None, None, :2]
            traj_scores = outputs.motion_cls[i, cand.slot].softmax(dim=-1)
            res.update(trajs=trajs, traj_scores=traj_scores,
                       top_traj=trajs[torch.arange(len(cand.slot), device=trajs.device), traj_scores.argmax(dim=-1)])  # fmt: skip
        return res


class Candidates(NamedTuple):
    """Decode candidates of one sample: the slot each comes from, its score and class, and whether
    the class is the slot's best (only then does it carry the slot's track id)."""

    slot: Tensor
    score: Tensor
    label: Tensor
    primary: Tensor

    def take(self, idx: Tensor) -> Candidates:
        return Candidates(*(t[idx] for t in self))

    def track_ids(self, slot_ids: Tensor) -> Tensor:
        """Each candidate's track id from its slot's ``slot_ids``, -1 (none) where not its slot's best class."""
        return torch.where(self.primary, slot_ids[self.slot], -1)


def _restrict_to_observable(
    matches: list[tuple[Tensor, Tensor]], targets: list[Targets]
) -> list[tuple[Tensor, Tensor]]:
    out = []
    for (qi, ti), t in zip(matches, targets, strict=True):
        keep = t.observable[ti]
        out.append((qi[keep], ti[keep]))
    return out


def build_model(
    preset: str = "sim-small", backbone: nn.Module | None = None, **switches: object
) -> BeyondSightModel:
    """`BeyondSightModel` of a preset (`config.preset`) with switches / overrides applied."""
    from beyondsight.model.config import preset as make_config

    return BeyondSightModel(make_config(preset, **switches), backbone=backbone)
