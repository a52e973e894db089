"""The model can learn: on four synthetic LiDAR frames it drives its detection loss down by >= 80 %
and decodes the right boxes.

Each frame holds three boxes (cars and pedestrians at random poses) rasterised as LiDAR-like point
clusters on their faces, plus ground clutter. A tiny config of the full BeyondSight model (all
switches on) is trained on stage 1 (perception) for 150 AdamW steps on the CPU.
"""

from __future__ import annotations

import math

import pytest
import torch
from tiny_parts import SMALL

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model import Batch, build_model

CAR, PEDESTRIAN = DETECTION_NAMES.index("car"), DETECTION_NAMES.index("pedestrian")
SIZES = {CAR: (1.9, 4.5, 1.6), PEDESTRIAN: (0.7, 0.7, 1.8)}
GROUND_Z = -1.0


def box_surface_points(box: torch.Tensor, n: int, g: torch.Generator) -> torch.Tensor:
    """``(n, 5)`` points on the faces of a box ``(9,)`` (one coordinate pushed to +-0.5 of the extent)."""
    x, y, z, width, length, height, yaw = box[:7].tolist()
    u = torch.rand(n, 3, generator=g) - 0.5
    face = torch.randint(0, 3, (n,), generator=g)
    side = torch.where(torch.rand(n, generator=g) < 0.5, -0.5, 0.5)
    u[torch.arange(n), face] = side
    local = u * torch.tensor([length, width, height])
    c, s = math.cos(yaw), math.sin(yaw)
    px = c * local[:, 0] - s * local[:, 1] + x
    py = s * local[:, 0] + c * local[:, 1] + y
    return torch.stack([px, py, local[:, 2] + z, torch.full((n,), 120.0), torch.zeros(n)], dim=1)


def synthetic_frame(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    labels = torch.tensor([CAR, PEDESTRIAN])[torch.randint(0, 2, (3,), generator=g)]
    boxes = []
    for lab in labels.tolist():
        xy = torch.rand(2, generator=g) * 36 - 18
        width, length, height = SIZES[lab]
        yaw = float(torch.rand(1, generator=g)) * 2 * math.pi - math.pi
        boxes.append(
            torch.tensor([xy[0], xy[1], GROUND_Z + height / 2, width, length, height, yaw, 0.0, 0.0])
        )
    box_t = torch.stack(boxes)
    clusters = [
        box_surface_points(b, 150 if lab == CAR else 60, g)
        for b, lab in zip(box_t, labels.tolist(), strict=True)
    ]
    ground = torch.cat(
        [
            torch.rand(300, 2, generator=g) * 50 - 25,
            torch.full((300, 1), GROUND_Z),
            torch.full((300, 2), 20.0),
        ],
        1,
    )
    return torch.cat([*clusters, ground]), box_t, labels


@pytest.mark.slow
def test_model_overfits_a_handful_of_frames_and_decodes_their_boxes() -> None:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    frames = [synthetic_frame(g) for _ in range(4)]
    b = len(frames)
    batch = Batch(
        prev_to_cur=torch.eye(4).expand(b, 4, 4).clone(),
        dt=torch.full((b,), 0.5),
        scene_start=torch.ones(b, dtype=torch.bool),
        ego_status=torch.zeros(b, 6),
        command=torch.full((b,), 2),
        points=[f[0] for f in frames],
        gt_boxes=[f[1] for f in frames],
        gt_labels=[f[2] for f in frames],
        gt_observable=[torch.ones(3, dtype=torch.bool)] * b,
    )
    model = build_model(
        "sim-small",
        **SMALL,
    )
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-3)
    losses = []
    for _ in range(150):
        out, _ = model(batch, None, stage=1)
        loss = model.loss(out, batch, stage=1)["total"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 25.0)
        opt.step()
        losses.append(loss.item())
    assert losses[-1] <= 0.2 * losses[0], (losses[0], losses[-1])

    model.eval()
    with torch.no_grad():
        decoded = model.decode(model(batch, None, stage=1)[0])
    for (_, gt_boxes, gt_labels), det in zip(frames, decoded, strict=True):
        top = det["boxes"][:3]
        dist = torch.cdist(gt_boxes[:, :2], top[:, :2])
        nearest = dist.argmin(dim=1)
        assert sorted(nearest.tolist()) == [0, 1, 2]  # each GT has its own top-3 detection
        assert dist.min(dim=1).values.max() < 1.0
        assert torch.equal(det["labels"][:3][nearest], gt_labels)
        assert det["scores"][2] > 3 * det["scores"][3]  # and nothing else scores alike
