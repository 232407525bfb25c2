"""Blocks (server/boards/blocks.py) and the rank index over them (server.boards.live.RankIndex) read as the
plain arrays they stand for, through random inserts and deletes with blocks of a few rows."""

from __future__ import annotations

import numpy as np
import pytest

from server.boards.blocks import Blocks
from server.boards.live import RankIndex


def _check(blocks: Blocks, plain: dict[str, np.ndarray]) -> None:
    assert len(blocks) == len(plain["a"])
    for name, values in plain.items():
        assert blocks.column(name).tolist() == values.tolist()
        at = np.arange(len(values))[::-2]
        assert blocks.take(name, at).tolist() == values[at].tolist()
    assert all(len(p["a"]) <= 2 * blocks.block for p in blocks.parts)


@pytest.mark.parametrize("block", [1, 3, 8])
def test_blocks_read_as_the_arrays_they_stand_for(block):
    rng = np.random.default_rng(block)
    plain = {"a": np.arange(10, dtype=np.int64) * 2, "b": np.linspace(0, 1, 10)}
    blocks = Blocks.of(plain, block)
    _check(blocks, plain)
    for _ in range(60):
        n = len(plain["a"])
        if rng.random() < 0.5 or n < 4:
            at = np.sort(rng.integers(0, n + 1, size=rng.integers(1, 5)))
            new = {"a": rng.integers(100, 200, size=len(at)), "b": rng.random(len(at))}
            blocks = blocks.insert(at, new)
            plain = {k: np.insert(v, at, new[k]) for k, v in plain.items()}
        else:
            at = rng.choice(n, size=rng.integers(1, 4), replace=False)
            before = {k: blocks.column(k).copy() for k in plain}  # an earlier Blocks never changes
            old = blocks
            blocks = blocks.delete(at)
            assert all(old.column(k).tolist() == v.tolist() for k, v in before.items())
            plain = {k: np.delete(v, at) for k, v in plain.items()}
        _check(blocks, plain)
    wanted = plain["a"][[0, -1]]
    assert blocks.find("a", wanted).tolist() == np.flatnonzero(np.isin(plain["a"], wanted)).tolist()
    blocks = blocks.with_column("c", plain["a"] + 1)
    assert blocks.column("c").tolist() == (plain["a"] + 1).tolist()


def test_sorted_blocks_find_where_values_go_as_searchsorted_does():
    keys = np.array([1, 1, 2, 2, 2, 5, 7, 7, 9], dtype=np.int64)
    blocks = Blocks.of({"k": keys, "m": np.zeros(len(keys), dtype=np.int64)}, 2)
    probes = np.array([0, 1, 2, 3, 5, 7, 8, 9, 10])
    for side in ("left", "right"):
        assert blocks.lower_bound("k", probes, side).tolist() == np.searchsorted(keys, probes, side).tolist()
    # the board's order: (k, m) compared in turn
    assert blocks.lex_bound(("k", "m"), (2, 0)) == 2 and blocks.lex_bound(("k", "m"), (2, 1)) == 5
    assert blocks.lex_bound(("k", "m"), (10, 0)) == len(keys) and blocks.lex_bound(("k", "m"), (0, 0)) == 0


def test_the_rank_index_ranks_as_a_sorted_array_through_changes():
    rng = np.random.default_rng(0)
    keys = rng.choice([1.0, 1.5, 2.0, np.nan], size=30)
    ids = np.arange(30, dtype=np.int64)
    index = RankIndex.of(keys, ids, 2)
    kept = {int(i): float(k) for i, k in zip(ids, keys) if not np.isnan(k)}
    next_id = 30
    for _ in range(40):
        gone = [(kept[i], i) for i in rng.choice(sorted(kept), size=2, replace=False).tolist()]
        new = [(float(rng.choice([1.0, 1.25, 3.0, np.nan])), next_id), (1.5, next_id + 1)]
        next_id += 2
        index = index.changed(gone, new)
        for _, i in gone:
            del kept[i]
        kept |= {i: k for k, i in new if not np.isnan(k)}
        ordered = np.sort(np.array(list(kept.values())))
        probes = np.array([0.5, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0])
        assert index.ranks(probes).tolist() == (1 + np.searchsorted(ordered, probes)).tolist()
        nth = ordered[2]
        placed, ranks = index.placed(3)
        assert sorted(placed.tolist()) == sorted(i for i, k in kept.items() if k <= nth)
        assert ranks.tolist() == [1 + int(np.sum(ordered < kept[i])) for i in placed.tolist()]
