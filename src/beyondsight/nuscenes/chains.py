"""The prev/next chains of a version's sample, sample_data and sample_annotation tables (steps 4 and 5
of `validator`): mutual links, strictly increasing time, one owner (scene / sensor / instance) per
chain, sweeps between their sample's neighbours, and one chain per owner whose length and ends are
what the owner record says.

Vectorised over record indices: a constant number of NumPy passes, whatever the table size.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .schema import record_error


def link_indices(records: list[dict], index: dict[str, int], field: str) -> np.ndarray:
    return np.fromiter(
        (index[r[field]] if r[field] else -1 for r in records), dtype=np.int64, count=len(records)
    )


def check_chain(
    table: str,
    records: list[dict],
    prev: np.ndarray,
    nxt: np.ndarray,
    time: np.ndarray,
    group: np.ndarray,
    group_what: str,
    group_names: Sequence[str],
) -> None:
    """The chain links ``prev`` / ``nxt`` (record indices, -1: none) are mutual, strictly increasing
    in ``time`` and never cross ``group`` (the owner, named by ``group_what`` / ``group_names``)."""
    n = len(records)
    if n == 0:
        return
    me = np.arange(n)
    has_next, has_prev = nxt >= 0, prev >= 0
    nxt_safe, prev_safe = np.where(has_next, nxt, 0), np.where(has_prev, prev, 0)

    checks = (
        (
            has_next & (prev[nxt_safe] != me),
            "next",
            lambda k: f"points to {records[nxt[k]]['token']} whose prev is {records[nxt[k]]['prev']!r}",
        ),
        (
            has_prev & (nxt[prev_safe] != me),
            "prev",
            lambda k: f"points to {records[prev[k]]['token']} whose next is {records[prev[k]]['next']!r}",
        ),
        (
            has_next & (time[nxt_safe] <= time),
            "next",
            lambda k: (
                f"not time-ordered: points to {records[nxt[k]]['token']} at t={int(time[nxt[k]])}, "
                f"not after this record's t={int(time[k])}"
            ),
        ),
        (
            has_next & (group[nxt_safe] != group),
            "next",
            lambda k: (
                f"chain mixes {group_what}s: points to {records[nxt[k]]['token']} of {group_what} "
                f"{group_names[group[nxt[k]]]}, this record is of {group_names[group[k]]}"
            ),
        ),
    )
    for bad, field, problem in checks:  # the first failed check names its first record
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise record_error(table, records[k]["token"], field, problem(k))


def check_owners(
    table: str,
    records: list[dict],
    prev: np.ndarray,
    nxt: np.ndarray,
    group: np.ndarray,
    owner_table: str,
    owners: list[dict],
    index: dict[str, int],
    fields: tuple[str, str, str],
    counts_given: np.ndarray,
) -> None:
    """One chain per owner (instance / scene) whose count, first and last match the owner record."""
    n_owner = len(owners)
    heads = np.flatnonzero(prev < 0)
    tails = np.flatnonzero(nxt < 0)
    per_owner = np.bincount(group[heads], minlength=n_owner)
    if (per_owner > 1).any():
        g = int(np.flatnonzero(per_owner > 1)[0])
        second = heads[group[heads] == g][1]
        raise record_error(
            table,
            records[second]["token"],
            "prev",
            f"starts a second chain of {owner_table} {owners[g]['token']} (its chain is split)",
        )
    head_of = np.full(n_owner, -1, dtype=np.int64)
    tail_of = np.full(n_owner, -1, dtype=np.int64)
    head_of[group[heads]] = heads
    tail_of[group[tails]] = tails
    counts = np.bincount(group, minlength=n_owner)
    count_field, first_field, last_field = fields

    bad = counts_given != counts
    if bad.any():
        g = int(np.flatnonzero(bad)[0])
        raise record_error(
            owner_table,
            owners[g]["token"],
            count_field,
            f"is {int(counts_given[g])} but {table} has {int(counts[g])} records of it",
        )
    empty = counts == 0
    if empty.any():
        g = int(np.flatnonzero(empty)[0])
        raise record_error(owner_table, owners[g]["token"], first_field, f"has no {table} records")
    for field, want in ((first_field, head_of), (last_field, tail_of)):
        given = np.fromiter((index[o[field]] for o in owners), dtype=np.int64, count=n_owner)
        bad = given != want
        if bad.any():
            g = int(np.flatnonzero(bad)[0])
            where = "starts" if field == first_field else "ends"
            raise record_error(
                owner_table,
                owners[g]["token"],
                field,
                f"is {owners[g][field]} but its {table} chain {where} at {records[want[g]]['token']}",
            )


def check_sample_data_samples(
    sds: list[dict],
    sd_next: np.ndarray,
    sd_time: np.ndarray,
    sd_sensor: np.ndarray,
    sample_index: dict[str, int],
    s_prev: np.ndarray,
    s_next: np.ndarray,
    s_scene: np.ndarray,
    sample_ts: np.ndarray,
    channels: list[str],
) -> None:
    """How sample_data records (keyframes and sweeps) relate to their samples (step 4, vectorised)."""
    n = len(sds)
    if n == 0:
        return
    sd_sample = np.fromiter((sample_index[r["sample_token"]] for r in sds), np.int64, n)
    key = np.fromiter((r["is_key_frame"] for r in sds), bool, n)
    scene = s_scene[sd_sample]
    has_next = sd_next >= 0
    nxt = np.where(has_next, sd_next, 0)
    bad = has_next & (scene[nxt] != scene)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        other = sds[sd_next[k]]
        raise record_error(
            "sample_data",
            sds[k]["token"],
            "next",
            f"chain mixes scenes: points to {other['token']} of sample {other['sample_token']} in "
            f"another scene than this record's sample {sds[k]['sample_token']}",
        )
    # a sweep lies strictly between its sample's neighbours in time
    prev_s, next_s = s_prev[sd_sample], s_next[sd_sample]
    lo = np.where(prev_s >= 0, sample_ts[np.maximum(prev_s, 0)], np.iinfo(np.int64).min)
    hi = np.where(next_s >= 0, sample_ts[np.maximum(next_s, 0)], np.iinfo(np.int64).max)
    bad = ~key & ((sd_time <= lo) | (sd_time >= hi))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise record_error(
            "sample_data",
            sds[k]["token"],
            "sample_token",
            f"non-key-frame at t={int(sd_time[k])} is not between the samples before and after its "
            f"sample {sds[k]['sample_token']} (t={int(sample_ts[sd_sample[k]])}): a sweep belongs to "
            "the sample nearest in time",
        )
    # one key-frame sample_data per sample and sensor (the devkit's `sample['data']` keeps one)
    n_sensor = len(channels)
    kf = np.flatnonzero(key)
    pair = sd_sample[kf] * n_sensor + sd_sensor[kf]
    order = np.argsort(pair, kind="stable")
    dup = np.flatnonzero(pair[order][1:] == pair[order][:-1])
    if dup.size:
        k = int(kf[order[dup[0] + 1]])
        raise record_error(
            "sample_data",
            sds[k]["token"],
            "is_key_frame",
            f"a second key-frame {channels[sd_sensor[k]]} sample_data for sample {sds[k]['sample_token']}",
        )
