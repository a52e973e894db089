"""The six cameras of a keyframe as the camera model's input: images and ``lidar2img`` matrices.

Per keyframe, from any nuScenes version through the devkit's tables: the key-frame ``sample_data``
of every ``CAM_*`` channel, its intrinsics and extrinsics (``calibrated_sensor``) and its own ego
pose (a camera fires at its own time, not the LiDAR's). ``lidar2img`` maps the model's frame, the
*keyframe's ego frame* (the LiDAR's ego pose, as the rest of the dataset), to pixels of the
network input: ``aug @ K @ cam_from_ego(cam time) @ global_from_ego(LiDAR time)``, homogeneous,
so that ``(u d, v d, d, 1) = lidar2img @ (x, y, z, 1)``.

Images are resized, cropped, flipped and rotated as SparseDrive's ``ResizeCropFlipImage`` does
(Sparse4D / SparseDrive ``data_aug_conf``: resize 0.40-0.47 of 1600 x 900, no bottom crop,
rotation within +-5.4 degrees, random horizontal flip; at test time the resize
``max(704 / 1600, 256 / 900)`` and a centred crop), in one bilinear affine warp with Pillow, and
normalised with the ImageNet mean and standard deviation of mmdet's ResNet configs. The same
augmentation matrix goes into ``lidar2img``, so the geometry stays exact. In training one draw
holds for a whole scene stream (SparseDrive keeps the augmentation of a sequence fixed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import BeyondSightError
from ..core.geometry import NDArrayFloat, se3_inverse, se3_matrix

#: nuScenes' camera channels in the order of SparseDrive's (and the devkit's) info files.
CAMERAS: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
#: mmdet's ImageNet normalisation (RGB, 0-255 scale).
IMAGE_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
IMAGE_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
#: SparseDrive's training augmentation of the images (relative to a 1600 x 900 original; the
#: resize range scales with the original's size, so smaller images are handled alike).
RESIZE_RANGE = (0.40, 0.47)
ROTATION_DEG = 5.4
ORIGINAL_SIZE = (900, 1600)


@dataclass(frozen=True)
class CameraView:
    """One camera of a keyframe: the image file, its intrinsics (3, 3), ego-frame -> camera (4, 4)."""

    channel: str
    filename: Path
    intrinsic: NDArrayFloat
    cam_from_ego: NDArrayFloat


@dataclass(frozen=True)
class ImageAug:
    """One draw of the image augmentation: resize factor relative to the test-time one, horizontal
    crop position in [0, 1], flip, rotation in degrees. `ImageAug()` is the test-time transform."""

    scale: float = 1.0
    crop_x: float = 0.5
    flip: bool = False
    rotation_deg: float = 0.0


def draw_image_aug(rng: np.random.Generator) -> ImageAug:
    """A training draw, SparseDrive's ranges (the resize relative to the test-time 0.44)."""
    test = max(256 / ORIGINAL_SIZE[0], 704 / ORIGINAL_SIZE[1])
    return ImageAug(
        scale=float(rng.uniform(*RESIZE_RANGE)) / test,
        crop_x=float(rng.uniform()),
        flip=bool(rng.uniform() < 0.5),
        rotation_deg=float(rng.uniform(-ROTATION_DEG, ROTATION_DEG)),
    )


def keyframe_views(
    nusc: Any, sample: dict, ego_from_global: NDArrayFloat, dataroot: Path
) -> list[CameraView]:
    """The six cameras of ``sample``; ``ego_from_global`` is the keyframe's (LiDAR) ego pose,
    inverted. A missing channel is a one-line error naming the sample."""
    views = []
    for channel in CAMERAS:
        token = sample["data"].get(channel)
        if token is None:
            raise BeyondSightError(
                f"sample.json token={sample['token']} field=data: no {channel} sample_data "
                f"(the camera model needs all of {', '.join(CAMERAS)})"
            )
        sd = nusc.get("sample_data", token)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        k = np.asarray(cs.get("camera_intrinsic") or [], dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise BeyondSightError(
                f"calibrated_sensor.json token={cs['token']} field=camera_intrinsic: needs a 3 x 3 matrix "
                f"for {channel}"
            )
        ego_cam_from_global = se3_inverse(se3_matrix(pose["translation"], pose["rotation"]))
        cam_from_ego_cam = se3_inverse(se3_matrix(cs["translation"], cs["rotation"]))
        cam_from_ego = cam_from_ego_cam @ ego_cam_from_global @ se3_inverse(ego_from_global)
        views.append(CameraView(channel, dataroot / sd["filename"], k, cam_from_ego))
    return views


def image_transform(original_hw: tuple[int, int], final_hw: tuple[int, int], aug: ImageAug) -> NDArrayFloat:
    """3 x 3 pixel transform original -> network input: resize, crop, flip, rotate about the centre."""
    h0, w0 = original_hw
    fh, fw = final_hw
    resize = max(fh / h0, fw / w0) * aug.scale
    nh, nw = h0 * resize, w0 * resize
    crop_y = nh - fh  # SparseDrive's bottom-aligned crop (bot_pct_lim 0)
    crop_x = max(0.0, nw - fw) * aug.crop_x
    m = np.array([[resize, 0.0, -crop_x], [0.0, resize, -crop_y], [0.0, 0.0, 1.0]])
    if aug.flip:
        m = np.array([[-1.0, 0.0, fw], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    if aug.rotation_deg:
        a = np.deg2rad(aug.rotation_deg)
        c, s = np.cos(a), np.sin(a)
        cx, cy = fw / 2, fh / 2
        rot = np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0.0, 0.0, 1.0]])
        m = rot @ m
    return m


def load_views(
    views: list[CameraView], final_hw: tuple[int, int], aug: ImageAug | None = None
) -> tuple[np.ndarray, NDArrayFloat]:
    """``images (V, 3, H, W)`` float32, normalised, and ``lidar2img (V, 4, 4)`` of ``views``."""
    from PIL import Image, UnidentifiedImageError

    aug = aug or ImageAug()
    fh, fw = final_hw
    images = np.empty((len(views), 3, fh, fw), dtype=np.float32)
    lidar2img = np.empty((len(views), 4, 4))
    for i, v in enumerate(views):
        try:
            with Image.open(v.filename) as im:
                rgb = im.convert("RGB")
        except (OSError, UnidentifiedImageError) as e:
            raise BeyondSightError(f"{v.filename}: cannot read the {v.channel} image ({e})") from None
        m = image_transform((rgb.height, rgb.width), final_hw, aug)
        inv = np.linalg.inv(m)  # Pillow's affine maps output pixels back to input pixels
        warped = rgb.transform(
            (fw, fh), Image.Transform.AFFINE, tuple(inv[:2].ravel()), Image.Resampling.BILINEAR
        )
        images[i] = ((np.asarray(warped, dtype=np.float32) - IMAGE_MEAN) / IMAGE_STD).transpose(2, 0, 1)
        k4 = np.eye(4)
        k4[:3, :3] = v.intrinsic
        a4 = np.eye(4)
        a4[:2, :2] = m[:2, :2]
        a4[:2, 2] = m[:2, 2]  # on (u d, v d, d) the affine's translation multiplies the depth d
        lidar2img[i] = a4 @ k4 @ v.cam_from_ego
    return images, lidar2img
