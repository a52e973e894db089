"""Circle NMS: the physical radii, class awareness, the Fast-NMS rule, and decode with and without it."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from test_model_beyondsight import lidar_batch
from tiny_parts import TINY

from beyondsight.core.classes import DETECTION_NAMES
from beyondsight.model import build_model
from beyondsight.model.nms import PHYSICAL_RADII, circle_nms

CAR, PED = DETECTION_NAMES.index("car"), DETECTION_NAMES.index("pedestrian")
RADII = torch.tensor(PHYSICAL_RADII)


def keep(xy: list[list[float]], score: list[float], label: list[int]) -> list[bool]:
    return circle_nms(torch.tensor(xy), torch.tensor(score), torch.tensor(label), RADII)[0].tolist()


def random_scenes(
    seed: int, n: int, side: float, labels: int, step: int = 1
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Generator]]:
    """20 random (xy, score, label) scenes of ``n`` boxes on a ``side`` m square."""
    g = torch.Generator().manual_seed(seed)
    for _ in range(20):
        xy = torch.rand(n, 2, generator=g) * side
        score = torch.rand(n, generator=g)
        yield xy, score, torch.randint(0, labels, (n,), generator=g) * step, g


def test_a_second_car_within_2_m_is_a_duplicate_a_pedestrian_is_not() -> None:
    assert keep([[0, 0], [1.5, 0], [0, 0], [4, 0]], [0.5, 0.9, 0.8, 0.4], [CAR, CAR, PED, CAR]) == [
        False,
        True,
        True,
        True,
    ]


def test_pedestrians_use_half_a_metre_and_ties_keep_the_earlier() -> None:
    assert keep([[0, 0], [0.4, 0], [0, 0.6]], [0.7, 0.7, 0.7], [PED, PED, PED]) == [True, False, True]


def test_fast_nms_rule_on_random_scenes() -> None:
    for xy, score, label, _ in random_scenes(0, 60, 20.0, len(DETECTION_NAMES)):
        k = circle_nms(xy, score, label, RADII)[0]
        d = torch.cdist(xy, xy)
        for j in range(len(xy)):
            higher = (score > score[j]) & (label == label[j]) & (d[:, j] < RADII[label])
            assert bool(k[j]) == (not bool(higher.any()))  # kept exactly when no higher box is near


def test_decode_keeps_no_same_class_pair_within_the_radius() -> None:
    torch.manual_seed(0)
    cfg = dict(TINY, num_decode=24)  # every query, so that duplicates exist
    model = build_model("sim-small", **cfg)
    out, _ = model(lidar_batch(1, scene_start=True), None)
    # move two queries onto one spot with the same class so that NMS has something to drop
    out.posterior.anchor[0, 1, :2] = out.posterior.anchor[0, 0, :2] + 0.3
    out.posterior.cls[0, :2] = out.posterior.cls[0, 0]
    with_nms = model.decode(out)[0]
    plain = build_model("sim-small", **cfg, decode_nms_radius=None, track_handover=False)
    plain.load_state_dict(model.state_dict())
    without = plain.decode(out)[0]
    assert len(without["scores"]) == 24 and len(with_nms["scores"]) < 24
    xy, lab = with_nms["boxes"][:, :2], with_nms["labels"]
    close = (
        (torch.cdist(xy, xy) < RADII[lab][:, None])
        & (lab[:, None] == lab[None])
        & ~torch.eye(len(lab)).bool()
    )
    assert not bool(close.any())
    assert torch.all(with_nms["scores"][:-1] >= with_nms["scores"][1:])
    torch.testing.assert_close(with_nms["plan"], without["plan"])  # planning sees the plain top k
    survivors = set(with_nms["track_ids"].tolist())
    assert survivors <= set(out.track_ids[0].tolist())  # ids of this frame's slots (inherited or own)


def test_a_survivor_inherits_the_oldest_id_of_the_duplicates_it_drops() -> None:
    xy = torch.tensor([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [10.5, 0.0], [20.0, 0.0]])
    score = torch.tensor([0.9, 0.5, 0.8, 0.7, 0.6])
    label = torch.full((5,), CAR)
    ids = torch.tensor([7, 3, -1, 5, 9])
    keep, new = circle_nms(xy, score, label, RADII, ids)
    assert new is not None
    assert keep.tolist() == [True, False, True, False, True]
    assert new[keep].tolist() == [3, 5, 9]  # the fresh box takes the tracked slot's id; -1 takes one too


def test_inherited_ids_stay_unique_among_survivors() -> None:
    for xy, score, label, g in random_scenes(1, 80, 15.0, 2, step=PED):  # cars and pedestrians
        n = len(xy)
        ids = torch.randperm(n, generator=g)
        ids[torch.rand(n, generator=g) < 0.3] = -1
        keep, all_ids = circle_nms(xy, score, label, RADII, ids)
        assert all_ids is not None and circle_nms(xy, score, label, RADII)[0].equal(keep)
        new = all_ids[keep]
        valid = new[new >= 0]
        assert len(valid.unique()) == len(valid)
        assert bool(((new <= ids[keep]) | (ids[keep] < 0)).all())  # an id only gets older
