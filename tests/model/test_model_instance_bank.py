"""The explicit temporal state: resets, track ids, confidence decay and top-k caching."""

from __future__ import annotations

import torch

from beyondsight.model.instance_bank import (
    TemporalState,
    assign_track_ids,
    cache_instances,
    hand_over_track_ids,
    prepare_state,
    propagate_constant_velocity,
)


def _state(b: int = 2, k: int = 3, d: int = 4) -> TemporalState:
    return TemporalState.empty(b, k, d, 2, torch.device("cpu"))


def test_prepare_state_builds_an_empty_state_and_resets_samples_that_start_a_scene() -> None:
    s = prepare_state(None, torch.tensor([False, False]), torch.tensor([0.5, 0.5]), 2.0, 3, 4, 2)
    assert not bool(s.valid.any()) and s.feature.shape == (2, 3, 4)
    s.valid[:] = True
    s.track_ids[:] = torch.tensor([[1, 2, 3], [4, 5, 6]])
    s.queue_valid[:] = True
    r = prepare_state(s, torch.tensor([True, False]), torch.tensor([0.5, 3.0]), 2.0, 3, 4, 2)
    assert r.valid.tolist() == [False, False]  # scene start, and a 3 s gap
    assert (r.track_ids == -1).all() and not bool(r.queue_valid.any())
    keep = prepare_state(s, torch.tensor([True, False]), torch.tensor([0.5, 0.5]), 2.0, 3, 4, 2)
    assert keep.valid.tolist() == [False, True]
    assert keep.track_ids[1].tolist() == [4, 5, 6]


def test_propagated_slots_inherit_ids_and_confident_new_slots_get_fresh_ones() -> None:
    s = _state(b=2, k=2)
    s.valid[:] = torch.tensor([True, False])
    s.track_ids[:] = torch.tensor([[7, 3], [9, 9]])
    s.next_id[:] = torch.tensor([10, 0])
    conf = torch.tensor([[0.1, 0.9, 0.5, 0.1, 0.3], [0.9, 0.1, 0.5, 0.25, 0.0]])
    ids, nxt = assign_track_ids(conf, s, 0.2)
    assert ids.tolist() == [[7, 3, 10, -1, 11], [0, -1, 1, 2, -1]]
    assert nxt.tolist() == [12, 3]


def test_cache_keeps_the_top_k_with_decayed_confidence_of_propagated_slots() -> None:
    s = _state(b=1, k=2, d=1)
    s.valid[:] = True
    s.confidence[:] = torch.tensor([[0.9, 0.1]])
    n = 4
    logits = torch.logit(torch.tensor([[0.2, 0.05, 0.5, 0.3]]))[..., None].expand(1, n, 3)
    feature = torch.arange(n, dtype=torch.float32).view(1, n, 1)
    anchor = torch.zeros(1, n, 11)
    ids = torch.tensor([[5, 6, 7, 8]])
    new = cache_instances(s, feature, anchor, logits, ids, torch.tensor([9]), decay=0.6)
    # slot 0: max(0.9 * 0.6, 0.2) = 0.54 beats slot 2 (0.5); slot 1 decays to max(0.06, 0.05)
    assert new.feature.flatten().tolist() == [0.0, 2.0]
    torch.testing.assert_close(new.confidence, torch.tensor([[0.54, 0.5]]))
    assert new.track_ids.tolist() == [[5, 7]]
    assert bool(new.valid.all())


def test_constant_velocity_propagation_keeps_features() -> None:
    s = _state(b=1, k=1)
    s.anchor[0, 0, 7] = 1.0  # cos yaw
    s.anchor[0, 0, 8] = 4.0  # vx
    p = propagate_constant_velocity(s, torch.eye(4)[None], torch.tensor([0.5]))
    assert p.anchor[0, 0, 0] == 2.0
    assert p.feature is s.feature


def test_detach_and_reset_return_new_values() -> None:
    s = _state()
    s.valid[:] = True
    r = s.reset(torch.tensor([True, False]))
    assert s.valid.tolist() == [True, True] and r.valid.tolist() == [False, True]
    s.feature.requires_grad_(True)
    assert not s.detach().feature.requires_grad


def test_a_fresh_slot_that_replaces_a_lost_propagated_slot_continues_its_id() -> None:
    # propagated slots 0-2: 0 lost (0.1) next to fresh 3, 1 still confident next to fresh 4,
    # 2 lost with no fresh slot near; fresh 5 is alone, fresh 6 has no id; fresh 7 is a pedestrian
    # 1.5 m from slot 0
    xy = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [0.5, 0.0], [10.3, 0.0], [40.0, 0.0],
                        [0.6, 0.0], [1.5, 0.0]]])  # fmt: skip
    conf = torch.tensor([[0.1, 0.9, 0.05, 0.8, 0.7, 0.6, 0.1, 0.9]])
    label = torch.tensor([[0, 0, 0, 0, 0, 0, 0, 1]])
    ids = torch.tensor([[3, 4, 5, 10, 11, 12, -1, 13]])
    radius = torch.tensor([2.0, 0.5])
    out = hand_over_track_ids(xy, conf, label, ids, 3, radius, 0.2)
    # 3 takes 0's id (nearest, mutual); the pedestrian 7 is beyond its 0.5 m radius; 0 is released
    assert out.tolist() == [[-1, 4, 5, 3, 11, 12, -1, 13]]
    # with a car radius for 7 too, 3 and 7 both reach slot 0: the mutual nearest (3) wins, ids stay unique
    out = hand_over_track_ids(xy, conf, label, ids, 3, torch.tensor([2.0, 2.0]), 0.2)
    assert out.tolist() == [[-1, 4, 5, 3, 11, 12, -1, 13]]
    valid = out[out >= 0]
    assert len(valid.unique()) == len(valid)
