"""The model's interface contract: what goes in (`Batch`), what comes out (`Outputs`, `decode`).

Training and prediction code is written against this page; keep it in step with `beyondsight.py`.

Entry points
------------
- ``beyondsight.model.build_model(preset="sim-small", **switches) -> BeyondSightModel`` and
  ``beyondsight.model.config.preset(name, **overrides) -> ModelConfig``.
- ``model.forward(batch, state) -> (Outputs, TemporalState)``: one time step of B streams. The temporal
  state (instance bank, instance queue, previous posterior with its motion forecasts) is an explicit
  value: pass ``None`` at the start, then the state returned by the previous call. Samples with
  ``batch.scene_start`` (or a gap over 2 s) are reset inside ``forward``; the state is detached, so
  gradients never cross frames. ``forward(batch, state, stage=1)`` skips the motion/planning head
  (perception-only training; the prior then moves actors at constant velocity).
  ``model.initial_state(B)`` is the empty state; ``model.set_anchors(...)`` installs k-means anchors
  computed from training GT (`anchors.kmeans_anchors`, `anchors.kmeans_trajectories`).
- ``model.loss(outputs, batch, stage) -> dict[str, Tensor]`` with a ``"total"`` key; stage 1 =
  perception only, stage 2 = all heads.
- ``model.decode(outputs) -> list[dict]``, one per sample, tensors on the CPU:
  ``boxes (K, 9)`` x, y, z, w, l, h, yaw, vx, vy in the ego frame; ``scores (K,)``; ``labels (K,)``
  indices into `core.classes.DETECTION_NAMES`; ``track_ids (K,)`` (-1: below the tracking threshold);
  ``observability (K,)`` (ones without the head); ``trajs (K, 6, 12, 2)`` ego-frame positions;
  ``traj_scores (K, 6)``; ``plan (6, 2)`` ego-frame positions for the sample's command.

`Batch` (B samples: consecutive frames of B different scenes, streamed in time order)
-------------------------------------------------------------------------------------
Sensor input, one of:
- ``points``: list of B tensors ``(P_i, 5)`` x, y, z, intensity, ring in the ego frame (LiDAR), and
  optionally ``sensor_origin (B, 3)``, the LiDAR's position in the ego frame (the rays' origin of
  the visibility raster; the ego origin when absent);
- ``images (B, 6, 3, H, W)`` and ``lidar2img (B, 6, 4, 4)`` (ego frame -> pixel, homogeneous).
Per sample: ``prev_to_cur (B, 4, 4)`` maps points of the previous ego frame into the current one;
``dt (B,)`` seconds since the previous frame; ``scene_start (B,) bool``; ``ego_status (B, 6)``
(vx, vy, ax, ay, yaw_rate, speed); ``command (B,) long`` (0 right, 1 left, 2 straight).
Targets (optional at inference), ego frame: ``gt_boxes`` list of ``(M_i, 9)`` (decode's layout);
``gt_labels (M_i,) long``; ``gt_observable (M_i,) bool``; ``gt_track_ids (M_i,) long``;
``gt_future (M_i, 12, 2)`` future positions; ``gt_future_mask (M_i, 12) bool``; ``ego_future (B, 6, 2)``;
``ego_future_mask (B, 6) bool``; ``gt_unobs_state (M_i, 3)`` seconds unobservable, speed and
acceleration magnitude at the last observable state (the adaptive tolerance's t, v, a; optional).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Batch:
    """One time step of B streams; see the module docstring for every field's meaning."""

    prev_to_cur: Tensor
    dt: Tensor
    scene_start: Tensor
    ego_status: Tensor
    command: Tensor
    points: list[Tensor] | None = None
    sensor_origin: Tensor | None = None
    images: Tensor | None = None
    lidar2img: Tensor | None = None
    gt_boxes: list[Tensor] | None = None
    gt_labels: list[Tensor] | None = None
    gt_observable: list[Tensor] | None = None
    gt_track_ids: list[Tensor] | None = None
    gt_future: list[Tensor] | None = None
    gt_future_mask: list[Tensor] | None = None
    ego_future: Tensor | None = None
    ego_future_mask: Tensor | None = None
    gt_unobs_state: list[Tensor] | None = None

    @property
    def batch_size(self) -> int:
        return int(self.dt.shape[0])

    @property
    def has_targets(self) -> bool:
        return self.gt_boxes is not None and self.gt_labels is not None

    def to(self, device: torch.device | str) -> Batch:
        """A copy with every tensor on ``device``."""

        def move(v: object) -> object:
            if isinstance(v, Tensor):
                return v.to(device)
            if isinstance(v, list):
                return [x.to(device) for x in v]
            return v

        return Batch(**{f.name: move(getattr(self, f.name)) for f in dataclasses.fields(self)})


@dataclass
class DetOutput:
    """One decoder stage's predictions for N queries.

    ``cls (B, N, C)`` logits; ``anchor (B, N, 11)`` encoded boxes (see `anchors.py`);
    ``quality (B, N, 2)`` centerness and yawness logits, or None for heads without them;
    ``feature (B, N, D)`` the query features after the stage.
    """

    cls: Tensor
    anchor: Tensor
    feature: Tensor
    quality: Tensor | None = None


@dataclass
class Outputs:
    """Everything `forward` predicts for one time step.

    ``obs_layers``: the Observation Decoder's layers (the SparseDrive detection decoder), first to last.
    ``prior``: the Temporal Prior Decoder's K propagated hypotheses (None without the switch; computed
    but meaningless for samples without history, see ``prior_valid``). ``fusion``: the Posterior Fusion Decoder's output (None without the switch).
    ``posterior``: the set that is cached, tracked and passed to motion and planning (fusion output,
    else the last observation layer). ``prior_valid (B,)``: samples whose prior is real (not reset).
    Motion: ``motion_cls (B, N, 6)``, ``motion_reg (B, N, 6, 12, 2)`` positions relative to the agent
    (ego-frame axes); planning: ``plan_cls (B, 3, 6)``, ``plan_reg (B, 3, 6, 6, 2)`` ego-frame positions;
    ``ego_status (B, 6)``. Motion fields are None when the head was skipped (stage 1).
    Training: ``prev_gt_ids (B, K)`` the GT track id each propagated slot was assigned to in the
    previous frame (-1 none; None without that information), read by `BeyondSightModel.loss`, which
    sets ``posterior_gt_ids (B, N)`` for the next frame's state (`instance_bank.with_assignment`).
    """

    obs_layers: list[DetOutput]
    posterior: DetOutput
    track_ids: Tensor
    command: Tensor
    prior: DetOutput | None = None
    prior_valid: Tensor | None = None
    fusion: DetOutput | None = None
    observability: Tensor | None = None
    motion_cls: Tensor | None = None
    motion_reg: Tensor | None = None
    plan_cls: Tensor | None = None
    plan_reg: Tensor | None = None
    ego_status: Tensor | None = None
    prev_gt_ids: Tensor | None = None
    posterior_gt_ids: Tensor | None = None
