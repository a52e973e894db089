"""Model configuration as data: frozen dataclasses and the two presets.

Why dataclasses and not mmcv dict configs (SparseDrive's `projects/configs/*.py`): the fields are typed,
documented in one place and checked when built, and a preset is a plain function of its overrides.

Presets
-------
``sim-small``
    The simulator has no cameras, so the input is a LiDAR BEV raster (128 x 128 cells over
    x, y in [-51.2, 51.2] m, z in [-3, 5] m); embed 128, 4 heads, 300 anchors, 3 decoder layers,
    200 temporal instances: sized to train on 2 CPU cores. Decoding applies class-aware circle NMS
    (2 m vehicles, 0.5 m the rest; `nms.py`), which SparseDrive does not: after a few CPU epochs
    several queries still sit on one actor.
``nuscenes-r50``
    The paper's sizes (supplementary "Additional Implementation Details", SparseDrive-small stage 2):
    6 cameras at 704 x 256, ResNet-50 + FPN (strides 4/8/16/32, 256 channels), embed 256, 8 heads,
    900 anchors, 6 decoder layers, 600 temporal instances, confidence decay 0.6, 13 keypoints
    (7 fixed + 6 learned, as SparseDrive's code; the paper's text says 12).

Ablation switches (paper Table "Ablation study"): ``temporal_prior``, ``posterior_fusion``,
``unobs_supervision``, ``observability_head``. All off is the SparseDrive baseline. Posterior fusion
needs the temporal prior (it fuses the prior with the observation) and the observability head lives
in the fusion decoder, so those combinations are rejected when the config is built.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.core.errors import BeyondSightError
from beyondsight.model.nms import PHYSICAL_RADII

#: bumped whenever a code change alters what trained weights mean (a checkpoint made before it would
#: load but compute something else, or training now makes other weights); committed checkpoints record
#: it. 2: residual existence logits; 4: hidden actors stay with the slot that carried them;
#: 5: ... through drift (a carried assignment is recorded whatever the distance); 6: sim-small plans
#: from the ego odometry with a softmax plan-mode loss.
MODEL_REVISION = 6


@dataclass(frozen=True)
class BEVConfig:
    """LiDAR pillar raster and its small CNN (input of ``sim-small``)."""

    #: (x_min, y_min, z_min, x_max, y_max, z_max), metres in the ego frame.
    point_cloud_range: tuple[float, float, float, float, float, float] = (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0)
    #: raster cells (rows along y, columns along x).
    grid: tuple[int, int] = (128, 128)
    #: channels of the CNN stages; stage i has stride 2**i relative to the raster.
    channels: tuple[int, ...] = (32, 64, 128)
    #: convolutions per stage.
    blocks: int = 2
    #: divides the intensity column (the simulator and nuScenes use a 0-255 scale).
    intensity_scale: float = 255.0
    #: two more input channels from the rays of the sweep, free and unknown space
    #: (`encoders.visibility_raster`): what tells "occluded" from "seen empty".
    visibility: bool = False
    #: two more input channels from aggregated sweeps (points with a time-lag column, `train.dataset`
    #: ``lidar_sweeps``): the cell's mean time lag and the share of its points from the keyframe.
    sweep_features: bool = False
    #: LiDAR sweeps per keyframe: the keyframe's and the ``lidar_sweeps - 1`` before it, motion
    #: compensated into the keyframe's ego frame with a time-lag column (`train.dataset`); 1 is the
    #: keyframe alone. nuScenes detectors use 10 (20 Hz LiDAR); the simulator's sweeps are at 10 Hz.
    lidar_sweeps: int = 1
    #: two more input channels: the mean offset of a cell's points from its centre (x, y), so the
    #: raster keeps positions finer than its 0.8 m cells.
    subcell: bool = False


@dataclass(frozen=True)
class CameraConfig:
    """Multi-view camera input (input of ``nuscenes-r50``)."""

    num_cams: int = 6
    #: (H, W) of the network input.
    image_size: tuple[int, int] = (256, 704)
    backbone: Literal["resnet50"] = "resnet50"
    #: bottleneck blocks per ResNet stage: (3, 4, 6, 3) is ResNet-50; fewer (e.g. (1, 1, 1, 1)) make
    #: a small network of the same layout for tests and smoke runs.
    layers: tuple[int, int, int, int] = (3, 4, 6, 3)
    fpn_channels: int = 256
    strides: tuple[int, ...] = (4, 8, 16, 32)


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (SparseDrive stage 2; paper supplementary)."""

    cls_weight: float = 2.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    box_weight: float = 0.25
    #: weights of the 10 supervised box state dims (x, y, z, log w, log l, log h, sin, cos, vx, vy).
    box_dim_weights: tuple[float, ...] = (2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    #: Hungarian cost: cls weight and L1 weight with its own per-dim weights (yaw, velocity ignored).
    match_cls_weight: float = 2.0
    match_box_weight: float = 0.25
    match_dim_weights: tuple[float, ...] = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0)
    centerness_weight: float = 1.0
    yawness_weight: float = 1.0
    obs_weight: float = 1.0  # lambda_obs
    motion_cls_weight: float = 0.2
    motion_reg_weight: float = 0.2
    plan_cls_weight: float = 0.5
    #: the plan-mode classifier's loss: "focal" (SparseDrive: sigmoid focal on the winner mode) or
    #: "ce" (softmax cross-entropy over the command's modes). With batch 2 and 900 stage-2 steps the
    #: focal loss leaves the mode scores near uniform (docs/experiments.md "Why L2 is 5 m").
    plan_cls_loss: Literal["focal", "ce"] = "focal"
    plan_reg_weight: float = 1.0
    ego_status_weight: float = 1.0
    #: prior / fusion targets: what becomes of an unobservable actor that no propagated slot
    #: carried (`losses.match`): "hungarian" matches it like any target; "ignore" leaves it out
    #: (no query has any evidence of it, so matching one teaches the model to hallucinate).
    uncarried_hidden: Literal["hungarian", "ignore"] = "hungarian"
    #: centerness target of an unobservable GT box: "position" is ``exp(-|dxyz|)`` like any box;
    #: "tolerance" is ``exp(-max(0, |dxyz| - d_l(v, a, t)))``, the error beyond the evaluation's
    #: adaptive tolerance (`eval.tolerance_apply`), which grows with the time ``t`` it has been hidden,
    #: so the score ranks a hidden box by whether it will match, not by an error the metric forgives.
    hidden_centerness: Literal["position", "tolerance"] = "position"
    #: the tolerance of "tolerance" as ``{group: (alpha, beta, gamma)}`` (a fitted ``tolerance.json``'s
    #: ``coefficients``); None is the paper's table (`core.constants.PAPER_TOLERANCE`).
    hidden_centerness_tolerance: dict[str, Any] | None = None
    #: a weight per class (`DETECTION_NAMES` order) on each matched target's detection terms (its
    #: positive classification entry, box L1, centerness, yawness), the loss-side form of
    #: class-balanced sampling (Zhu et al. 2019, CBGS) for a streaming model, whose scenes cannot be
    #: resampled per class; `train.class_balance.class_weights` derives it from the training split.
    #: None weighs every class 1.
    class_weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.class_weights is not None:
            from beyondsight.core.classes import DETECTION_NAMES

            w = tuple(float(x) for x in self.class_weights)
            if len(w) != len(DETECTION_NAMES) or not all(math.isfinite(x) and x > 0 for x in w):
                raise ValueError(
                    f"class_weights must be {len(DETECTION_NAMES)} finite weights > 0 "
                    f"({', '.join(DETECTION_NAMES)}), not {self.class_weights!r}"
                )
            object.__setattr__(self, "class_weights", w)  # a JSON list in, a tuple kept
        if self.plan_cls_loss not in ("focal", "ce"):
            raise ValueError(f"plan_cls_loss must be 'focal' or 'ce', not {self.plan_cls_loss!r}")
        if self.uncarried_hidden not in ("hungarian", "ignore"):
            raise ValueError(
                f"uncarried_hidden must be 'hungarian' or 'ignore', not {self.uncarried_hidden!r}"
            )
        if self.hidden_centerness not in ("position", "tolerance"):
            raise ValueError(
                f"hidden_centerness must be 'position' or 'tolerance', not {self.hidden_centerness!r}"
            )
        if self.hidden_centerness_tolerance is not None:
            from beyondsight.eval.tolerance_apply import normalize_tolerance

            normalize_tolerance(self.hidden_centerness_tolerance)  # one-line error on a bad table

    def tolerance_coefficients(self) -> list[tuple[float, float, float]]:
        """(alpha, beta, gamma) of each class in `DETECTION_NAMES` order, for "tolerance"."""
        from beyondsight.eval.tolerance_apply import class_coefficients, normalize_tolerance

        return [tuple(r) for r in class_coefficients(normalize_tolerance(self.hidden_centerness_tolerance))]


@dataclass(frozen=True)
class ModelConfig:
    """Everything that shapes a BeyondSight / SparseDrive model."""

    name: str = "sim-small"
    input: Literal["lidar", "camera"] = "lidar"
    bev: BEVConfig | None = field(default_factory=BEVConfig)
    camera: CameraConfig | None = None
    num_classes: int = len(DETECTION_NAMES)
    embed_dims: int = 128
    num_heads: int = 4
    ffn_ratio: int = 4
    dropout: float = 0.0
    # --- detection (Sparse4D / SparseDrive) ---
    num_anchors: int = 300
    num_decoder_layers: int = 3
    num_temp_instances: int = 200
    confidence_decay: float = 0.6
    max_time_interval: float = 2.0
    num_fixed_keypoints: int = 7
    num_learned_keypoints: int = 6
    num_groups: int = 4
    #: detections kept by `decode` (SparseDrive: 300).
    num_decode: int = 100
    #: class-aware circle NMS radius (m) per class in `DETECTION_NAMES` order before the top
    #: ``num_decode`` are kept (`nms.py`); None: no NMS, as SparseDrive.
    decode_nms_radius: tuple[float, ...] | None = None
    #: a box the observability head calls hidden (o < 0.5) is scored by its class confidence alone,
    #: without the centerness factor: centerness learns the position error, which grows while an actor
    #: is hidden, whereas the evaluation's adaptive tolerance grows with it (docs/experiments.md).
    hidden_score_without_centerness: bool = False
    #: every (slot, class) pair is a decode candidate instead of each slot under its best class (Sparse4D's
    #: decoder without track ids): a slot whose class is in doubt, such as a bicycle the model reads as
    #: a pedestrian or a motorcycle, is output under each class, ranked among that class's boxes; only
    #: the best class keeps the track id. False: SparseDrive's decode, one class per slot.
    decode_per_class: bool = False
    #: a slot gets a new track id once its confidence reaches this (SparseDrive: 0.2).
    tracking_threshold: float = 0.2
    #: at inference a fresh slot that replaces a propagated slot on an actor continues its track id
    #: (`instance_bank.hand_over_track_ids`, within ``decode_nms_radius``); False: SparseDrive's ids.
    track_handover: bool = False
    #: the ego anchor's velocity is the ego's odometry over the last frame (from ``prev_to_cur``, which
    #: the temporal warp already uses) instead of the last predicted ego status: a LiDAR sweep
    #: motion-compensated by the ego poses shows no ego speed, so the planner otherwise cannot know it.
    #: On in sim-small.
    ego_odometry: bool = False
    # --- BeyondSight decoders (kept lightweight: < 5 % parameters in nuscenes-r50) ---
    prior_layers: int = 1
    prior_ffn_dims: int = 128
    fusion_ffn_dims: int = 128
    #: the Temporal Prior Decoder also sees each cached instance's observation evidence (peak own-slot
    #: observation confidence, time since and frames with support; `instance_bank.update_evidence`),
    #: so that it can tell an actor that was seen and is now hidden from a carried false positive.
    prior_evidence: bool = False
    #: the Posterior Fusion Decoder (and so the observability head) also sees the share of free and
    #: of unknown space under each box (`fusion.box_visibility`, from the raster of
    #: ``BEVConfig.visibility``), through a zero-initialised projection: a carried box in seen-empty
    #: space is a false positive, one in a LiDAR shadow may be a hidden actor.
    visibility_evidence: bool = False
    #: the fusion keeps a propagated actor's prior only while no other observation query on it
    #: reaches min(prior confidence, this) (`fusion.select_proposals`).
    fusion_observed_threshold: float = 0.2
    # --- motion and planning ---
    fut_ts: int = 12
    fut_mode: int = 6
    ego_fut_ts: int = 6
    ego_fut_mode: int = 6
    num_commands: int = 3
    #: the plan heads predict displacements from the constant-velocity plan of the ego odometry
    #: (``ego_odometry``), not from the ego's position: a planner that has learned nothing yet
    #: already plans as the "ego status alone" reference (`eval.planning.constant_velocity_plans`),
    #: and training only has to learn where the ego turns or brakes.
    plan_from_odometry: bool = False
    queue_length: int = 4
    num_motion_blocks: int = 3
    num_det_keys: int = 50
    #: collision-aware rescoring: agents above this score take part.
    collision_score_threshold: float = 0.3
    #: the plan is the mean of the command's modes weighted by the softmax of their collision-rescored
    #: scores, instead of the best-scoring mode (SparseDrive's choice): a decode rule for an uncertain
    #: mode choice; a colliding mode gets no weight unless every mode collides. Measured on
    #: `--preset large`: L2 no lower, fewer collisions for BeyondSight (docs/experiments.md).
    plan_mode_average: bool = False
    # --- ablation switches ---
    temporal_prior: bool = True
    posterior_fusion: bool = True
    unobs_supervision: bool = True
    observability_head: bool = True
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.input == "lidar" and self.bev is None:
            raise ValueError("input 'lidar' needs a BEVConfig")
        if self.input == "camera" and self.camera is None:
            raise ValueError("input 'camera' needs a CameraConfig")
        if self.posterior_fusion and not self.temporal_prior:
            raise ValueError("posterior_fusion fuses the temporal prior: it needs temporal_prior=True")
        if self.visibility_evidence and not (
            self.posterior_fusion and self.bev is not None and self.bev.visibility
        ):
            raise ValueError(
                "visibility_evidence needs posterior_fusion and a BEV input with bev.visibility=True"
            )
        if self.plan_from_odometry and not self.ego_odometry:
            raise ValueError("plan_from_odometry extrapolates the ego odometry: it needs ego_odometry=True")
        if self.prior_evidence and not self.temporal_prior:
            raise ValueError("prior_evidence is an input of the temporal prior: needs temporal_prior=True")
        if self.observability_head and not self.posterior_fusion:
            raise ValueError(
                "the observability head is part of the fusion decoder: needs posterior_fusion=True"
            )
        if not 0 < self.num_temp_instances < self.num_anchors:
            raise ValueError("need 0 < num_temp_instances < num_anchors")
        if self.embed_dims % self.num_heads or self.embed_dims % self.num_groups:
            raise ValueError("embed_dims must be divisible by num_heads and num_groups")
        if self.embed_dims % 8:
            raise ValueError("embed_dims must be divisible by 8 (anchor encoder split)")
        if self.decode_nms_radius is not None and len(self.decode_nms_radius) != self.num_classes:
            raise ValueError(
                f"decode_nms_radius needs one radius per class ({self.num_classes}), "
                f"got {len(self.decode_nms_radius)}"
            )
        if self.track_handover and self.decode_nms_radius is None:
            raise ValueError("track_handover needs decode_nms_radius (its radius per class)")
        if self.hidden_score_without_centerness and not self.observability_head:
            raise ValueError("hidden_score_without_centerness needs the observability head")

    @property
    def num_keypoints(self) -> int:
        return self.num_fixed_keypoints + self.num_learned_keypoints

    @property
    def is_baseline(self) -> bool:
        """True when every BeyondSight switch is off (the SparseDrive baseline)."""
        return not (
            self.temporal_prior or self.posterior_fusion or self.unobs_supervision or self.observability_head
        )

    @property
    def point_cloud_range(self) -> tuple[float, ...]:
        """The BEV range, or the nuScenes detection range for cameras (used by default anchors)."""
        if self.bev is not None:
            return self.bev.point_cloud_range
        return (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)


SWITCHES: tuple[str, ...] = ("temporal_prior", "posterior_fusion", "unobs_supervision", "observability_head")


def _sim_small() -> dict[str, Any]:
    # circle NMS: a few CPU epochs leave duplicate queries on an actor (model/nms.py)
    # and the fresh query that takes an actor over continues its track id (instance_bank.py);
    # a motion-compensated sweep holds no ego speed, so the planner gets the odometry, and a short
    # stage 2 learns the plan mode from a softmax loss (docs/experiments.md "Why L2 is 5 m")
    return {
        "name": "sim-small",
        "decode_nms_radius": PHYSICAL_RADII,
        "track_handover": True,
        "ego_odometry": True,
        "loss": LossConfig(plan_cls_loss="ce"),
    }


def _nuscenes_r50() -> dict[str, Any]:
    return {
        "name": "nuscenes-r50",
        "input": "camera",
        "bev": None,
        "camera": CameraConfig(),
        "embed_dims": 256,
        "num_heads": 8,
        "num_groups": 8,
        "dropout": 0.1,
        "num_anchors": 900,
        "num_decoder_layers": 6,
        "num_temp_instances": 600,
        "num_decode": 300,
        "prior_ffn_dims": 512,
        "fusion_ffn_dims": 512,
    }


PRESETS = {"sim-small": _sim_small, "nuscenes-r50": _nuscenes_r50}


def preset(name: str, **overrides: Any) -> ModelConfig:
    """The named preset with ``overrides`` (any `ModelConfig` field, switches included) applied.

    ``baseline=True`` is a shorthand for all four switches off (SparseDrive).
    """
    if name not in PRESETS:
        raise BeyondSightError(f"unknown preset {name!r} (choose from {', '.join(sorted(PRESETS))})")
    values = PRESETS[name]()
    if overrides.pop("baseline", False):
        values.update(dict.fromkeys(SWITCHES, False))
    known = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = set(overrides) - known
    if unknown:
        raise BeyondSightError(
            f"model override: unknown ModelConfig field(s) {', '.join(sorted(unknown))} "
            f"(known: {', '.join(sorted(known))})"
        )
    for key, value in overrides.items():
        _check_type(key, value, values.get(key, getattr(ModelConfig, key, None)))
    values.update(overrides)
    return ModelConfig(**values)


def _check_type(key: str, value: Any, current: Any) -> None:
    """An override of the preset value's type (an int for a float, a list for a tuple): a string
    where a number belongs would otherwise fail deep inside the model's construction."""
    if current is None or value is None:
        return
    if isinstance(current, bool) or isinstance(value, bool):
        ok = isinstance(value, bool) and isinstance(current, bool)
    elif isinstance(current, int | float):
        ok = isinstance(value, int | float) and (isinstance(current, float) or isinstance(value, int))
    elif isinstance(current, tuple):
        ok = isinstance(value, tuple | list)
    else:
        ok = isinstance(value, type(current))
    if not ok:
        raise BeyondSightError(
            f"model override {key}: {value!r} is a {type(value).__name__}, the preset's value "
            f"{current!r} a {type(current).__name__}"
        )
