"""Scene-consistent 3D augmentation of LiDAR training frames: a yaw rotation, a mirror across the
ego's x axis and a global scale, drawn once per scene stream and applied to everything alike.

The detector of the embedded data overfits 30 training scenes seen without augmentation (issue 20:
mAP_obs 0.470 on training scenes, 0.297 on val). The usual LiDAR remedy (global rotation, flip and
scaling, as in CenterPoint / BEVFusion) must, for a streaming model, hold for a whole stream: the
instance bank carries boxes from frame to frame through ``prev_to_cur``, so every frame of a scene
gets the same transform ``A = s R(yaw) F`` and the frame-to-frame motion is conjugated,
``A prev_to_cur A^-1``, which stays rigid. Points, sensor origin, boxes (centre, size x s, yaw,
velocity), GT futures, the ego future and the ego status move with ``A``; a mirror swaps the left
and right driving commands and negates the yaw rate.

The plan anchors and the ego instance are defined along the ego's heading (+x), which a rotation
turns away, so the training loop augments stage 1 (perception) only. Camera frames are not
augmented here: their images would have to move with the scene (SparseDrive augments them in 2D,
`cameras.draw_image_aug`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core.ego import COMMAND_LEFT, COMMAND_RIGHT
from ..core.types import NDArrayFloat
from .dataset import Frame

#: the draw's ranges: +-22.5 degrees of yaw, half the frames mirrored, 0.95-1.05 scale
MAX_YAW_RAD = np.pi / 8
FLIP_PROBABILITY = 0.5
SCALE_RANGE = (0.95, 1.05)


@dataclass(frozen=True)
class SceneAug:
    """One draw: rotation about the ego's z axis (radians), mirror y -> -y (applied first), scale."""

    yaw: float = 0.0
    flip: bool = False
    scale: float = 1.0

    def matrix(self) -> NDArrayFloat:
        """``A`` (3, 3) = scale x rotation x mirror."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        mirror = np.diag([1.0, -1.0 if self.flip else 1.0, 1.0])
        return self.scale * rot @ mirror


def draw_scene_aug(rng: np.random.Generator) -> SceneAug:
    """A training draw within `MAX_YAW_RAD`, `FLIP_PROBABILITY` and `SCALE_RANGE`."""
    return SceneAug(
        yaw=float(rng.uniform(-MAX_YAW_RAD, MAX_YAW_RAD)),
        flip=bool(rng.uniform() < FLIP_PROBABILITY),
        scale=float(rng.uniform(*SCALE_RANGE)),
    )


def augment_frame(f: Frame, aug: SceneAug) -> Frame:
    """``f`` with ``aug`` applied to every geometric field (see the module docstring)."""
    if aug == SceneAug():
        return f
    if f.images is not None:
        raise ValueError("scene augmentation is for LiDAR frames; camera frames use the image augmentation")
    a = aug.matrix()
    a2 = a[:2, :2]
    hom = np.eye(4)
    hom[:3, :3] = a
    points = f.points.copy()
    points[:, :3] = (points[:, :3].astype(np.float64) @ a.T).astype(points.dtype)
    boxes = f.boxes.copy()
    if len(boxes):
        boxes[:, :3] = boxes[:, :3] @ a.T
        boxes[:, 3:6] = boxes[:, 3:6] * aug.scale
        yaw = -boxes[:, 6] if aug.flip else boxes[:, 6]
        boxes[:, 6] = (yaw + aug.yaw + np.pi) % (2 * np.pi) - np.pi
        boxes[:, 7:9] = boxes[:, 7:9] @ a2.T
    future = np.where(f.future_mask[..., None], f.future @ a2.T, 0.0)
    ego_future = np.where(f.ego_future_mask[:, None], f.ego_future @ a2.T, 0.0)
    status = f.ego_status.copy()
    status[0:2] = a2 @ status[0:2]
    status[2:4] = a2 @ status[2:4]
    status[4] = -status[4] if aug.flip else status[4]
    status[5] = status[5] * aug.scale
    command = (
        {COMMAND_LEFT: COMMAND_RIGHT, COMMAND_RIGHT: COMMAND_LEFT}.get(f.command, f.command)
        if aug.flip
        else f.command
    )
    return replace(
        f,
        points=points,
        boxes=boxes,
        future=future,
        ego_future=ego_future,
        ego_status=status,
        command=command,
        prev_to_cur=hom @ f.prev_to_cur @ np.linalg.inv(hom),
        sensor_origin=None if f.sensor_origin is None else a @ f.sensor_origin,
    )
