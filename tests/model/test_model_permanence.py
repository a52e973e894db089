"""Object permanence, the paper's claim in miniature: an actor seen and then occluded stays in the
BeyondSight posterior (same track, low observability), while the SparseDrive baseline drops it.

Four 3-frame streams, each with one parked car: visible (LiDAR points on its faces) in frames 0
and 1, occluded (no points; its GT box unobservable) in frame 2. Both models are trained on these
streams for 60 stage-1 steps (state carried through each stream), with the same tiny config; the
baseline sees the observable boxes only, as SparseDrive.
"""

from __future__ import annotations

import math

import pytest
import torch
from tiny_parts import SMALL

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model import Batch, BeyondSightModel, build_model

CAR = DETECTION_NAMES.index("car")
GROUND_Z = -1.0


def box_surface_points(box: torch.Tensor, n: int, g: torch.Generator) -> torch.Tensor:
    """``(n, 5)`` points on the faces of a box ``(9,)``."""
    x, y, z, width, length, height, yaw = box[:7].tolist()
    u = torch.rand(n, 3, generator=g) - 0.5
    u[torch.arange(n), torch.randint(0, 3, (n,), generator=g)] = torch.where(
        torch.rand(n, generator=g) < 0.5, -0.5, 0.5
    )
    local = u * torch.tensor([length, width, height])
    c, s = math.cos(yaw), math.sin(yaw)
    px, py = c * local[:, 0] - s * local[:, 1] + x, s * local[:, 0] + c * local[:, 1] + y
    return torch.stack([px, py, local[:, 2] + z, torch.full((n,), 120.0), torch.zeros(n)], dim=1)


def streams(b: int, g: torch.Generator) -> tuple[list[torch.Tensor], list[Batch]]:
    cars = []
    for _ in range(b):
        xy = torch.rand(2, generator=g) * 30 - 15
        yaw = float(torch.rand(1, generator=g)) * 2 * math.pi - math.pi
        cars.append(torch.tensor([xy[0], xy[1], GROUND_Z + 0.8, 1.9, 4.5, 1.6, yaw, 0.0, 0.0]))
    frames = []
    for t in range(3):
        visible = t < 2
        pts = []
        for car in cars:
            ground = torch.cat(
                [
                    torch.rand(300, 2, generator=g) * 50 - 25,
                    torch.full((300, 1), GROUND_Z),
                    torch.full((300, 2), 20.0),
                ],
                dim=1,
            )
            pts.append(torch.cat([box_surface_points(car, 150, g), ground]) if visible else ground)
        frames.append(
            Batch(
                prev_to_cur=torch.eye(4).expand(b, 4, 4).clone(),
                dt=torch.full((b,), 0.5),
                scene_start=torch.full((b,), t == 0),
                ego_status=torch.zeros(b, 6),
                command=torch.full((b,), 2),
                points=pts,
                gt_boxes=[c[None] for c in cars],
                gt_labels=[torch.tensor([CAR])] * b,
                gt_observable=[torch.tensor([visible])] * b,
            )
        )
    return cars, frames


def train(frames: list[Batch], **switches: bool) -> BeyondSightModel:
    torch.manual_seed(0)
    model = build_model(
        "sim-small",
        **SMALL,
        **switches,
    )
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-3)
    for _ in range(60):
        opt.zero_grad()
        state = None
        for f in frames:
            out, state = model(f, state, stage=1)
            model.loss(out, f, stage=1)["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 25.0)
        opt.step()
    return model.eval()


def run(model: BeyondSightModel, frames: list[Batch]) -> list[list[dict[str, torch.Tensor]]]:
    decoded, state = [], None
    with torch.no_grad():
        for f in frames:
            out, state = model(f, state, stage=1)
            decoded.append(model.decode(out))
    return decoded


def best_near(det: dict[str, torch.Tensor], car: torch.Tensor) -> int | None:
    near = ((det["boxes"][:, :2] - car[:2]).norm(dim=1) < 1.0).nonzero().flatten()
    return None if len(near) == 0 else int(near[det["scores"][near].argmax()])


@pytest.mark.slow
def test_an_occluded_actor_persists_in_beyondsight_and_vanishes_in_the_baseline() -> None:
    cars, frames = streams(4, torch.Generator().manual_seed(2))
    ours = run(train(frames), frames)
    base = run(train(frames, baseline=True), frames)
    for i, car in enumerate(cars):
        # visible frames: both detect the car
        for decoded in (ours, base):
            seen = best_near(decoded[1][i], car)
            assert seen is not None and decoded[1][i]["scores"][seen] > 0.3
        # occluded frame: BeyondSight keeps it, as the same track, and knows it is unobserved
        hidden, seen = best_near(ours[2][i], car), best_near(ours[1][i], car)
        assert hidden is not None and seen is not None
        assert ours[2][i]["scores"][hidden] > 0.3
        assert ours[2][i]["observability"][hidden] < 0.5 < ours[1][i]["observability"][seen]
        assert ours[2][i]["track_ids"][hidden] == ours[1][i]["track_ids"][seen] >= 0
        # the baseline has let it go
        gone = best_near(base[2][i], car)
        assert gone is None or base[2][i]["scores"][gone] < 0.1
