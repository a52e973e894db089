"""Label assignment at unobservable timestamps: a hidden actor stays with the slot that carried it."""

from __future__ import annotations

import torch

from beyondsight.model.anchors import encode_boxes
from beyondsight.model.batch import DetOutput
from beyondsight.model.config import LossConfig
from beyondsight.model.instance_bank import TemporalState, cache_instances, with_assignment
from beyondsight.model.losses import Targets, assigned_track_ids, match


def _targets(observable: tuple[bool, bool] = (False, True)) -> Targets:
    """GT 0 (track 7) at the origin, GT 1 (track 9) 10 m ahead."""
    boxes = torch.tensor([[0.0, 0, 0, 2, 4, 1.5, 0, 0, 0], [10.0, 0, 0, 2, 4, 1.5, 0, 0, 0]])
    return Targets(boxes, torch.zeros(2, dtype=torch.long), torch.tensor(observable),
                   torch.arange(2), track_ids=torch.tensor([7, 9]))  # fmt: skip


def _det() -> DetOutput:
    # slot 0 sits on GT 1 (track 9), slot 2 on GT 0 (track 7), slot 1 far away
    centres = torch.tensor([[10.0, 0, 0], [40.0, 40, 0], [0.0, 0, 0], [30.0, -30, 0]])
    boxes = torch.cat([centres, torch.tensor([2.0, 4, 1.5, 0, 0, 0]).expand(4, 6)], 1)
    cls = torch.full((1, 4, 10), -4.0)
    cls[0, [0, 2], 0] = 3.0
    return DetOutput(cls=cls, anchor=encode_boxes(boxes)[None], feature=torch.zeros(1, 4, 8))


def test_hungarian_alone_follows_the_cost() -> None:
    (qi, ti), = match(_det(), [_targets()], LossConfig())  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 2, 1: 0}


def test_hidden_actor_stays_with_its_slot_and_the_rest_is_hungarian() -> None:
    # slot 1 carried track 7 last frame and 7 is hidden now: slot 1 keeps it although slot 2 is
    # closer; track 9 -> slot 0 by Hungarian
    prev = torch.tensor([[-1, 7, -1, 5]])  # track 5 is not among this frame's targets
    det = _det()
    det.anchor[0, 1, :2] = torch.tensor([3.0, 3.0])  # within the keep gate of GT 0
    (qi, ti), = match(det, [_targets()], LossConfig(), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 1, 1: 0}
    ids = assigned_track_ids(det, [_targets()], [(qi, ti)])
    # slot 1 is 4.2 m from its GT: a fresh Hungarian match this far would not be recorded (record
    # gate 2 m) ...
    assert ids is not None and ids.tolist() == [[9, -1, -1, -1]]
    # ... but slot 1 carried track 7 already: the assignment survives the drift
    ids = assigned_track_ids(det, [_targets()], [(qi, ti)], prev)
    assert ids is not None and ids.tolist() == [[9, 7, -1, -1]]
    det.anchor[0, 1, :2] = torch.tensor([6.0, 0.0])  # drifted beyond the keep gate: Hungarian decides
    (qi, ti), = match(det, [_targets()], LossConfig(), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 2, 1: 0}


def test_observable_actors_always_go_through_hungarian() -> None:
    det = _det()
    det.anchor[0, 1, :2] = torch.tensor([3.0, 3.0])
    prev = torch.tensor([[-1, 7, -1, -1]])
    (qi, ti), = match(det, [_targets((True, True))], LossConfig(), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 2, 1: 0}


def test_cached_instances_carry_the_track_of_the_slot_they_came_from() -> None:
    s = TemporalState.empty(1, 2, 8, 1, torch.device("cpu"), num_queries=4)
    cls = torch.tensor([[[0.0], [5.0], [-5.0], [4.0]]])  # top 2 by confidence: slots 1, 3
    new = cache_instances(s, torch.zeros(1, 4, 8), torch.zeros(1, 4, 11), cls,
                          torch.full((1, 4), -1), torch.tensor([0]), 0.6)  # fmt: skip
    new = with_assignment(new, torch.tensor([[4, 8, 6, -1]]))
    assert new.source is not None and new.source.tolist() == [[1, 3]]
    assert new.gt_ids is not None and new.gt_ids.tolist() == [[8, -1]]
    assert new.reset(torch.tensor([True])).gt_ids.tolist() == [[-1, -1]]


def test_a_hidden_actor_no_slot_carried_is_left_out_when_asked() -> None:
    prev = torch.tensor([[-1, -1, -1, 5]])  # nobody carried track 7 (hidden) into this frame
    (qi, ti), = match(_det(), [_targets()], LossConfig(), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 2, 1: 0}
    (qi, ti), = match(_det(), [_targets()], LossConfig(uncarried_hidden="ignore"), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {1: 0}
    # a carried hidden actor is still a target
    prev = torch.tensor([[-1, -1, 7, 5]])
    (qi, ti), = match(_det(), [_targets()], LossConfig(uncarried_hidden="ignore"), prev)  # fmt: skip
    assert dict(zip(ti.tolist(), qi.tolist(), strict=True)) == {0: 2, 1: 0}
