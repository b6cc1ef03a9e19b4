"""The workers' partition cache (workflows/partition_cache.py): the budget and its policy."""

import numpy as np

from starcal.workflows.partition_cache import ENV, PartitionCache, budget_bytes, nbytes


class Item:
    def __init__(self, mb):
        self.a = np.zeros(int(mb * 1e6) // 8)
        self.view = self.a[:10]  # a view of a held array counts once
        self.scratch = (np.zeros(0),)


def test_nbytes_counts_arrays_once():
    assert nbytes(Item(1.0)) == 1_000_000


def test_keeps_what_fits_and_admits_no_more():
    c = PartitionCache(lambda: 2.5e6)
    assert c.give("a", "fit1", Item(1)) and c.give("b", "fit1", Item(1))
    assert not c.give("c", "fit1", Item(1))  # full: the cyclic scan keeps a and b
    assert c.used_bytes == 2_000_000
    got = c.take("a", "fit1")
    assert got is not None and c.take("a", "fit1") is None  # out while in use
    assert c.used_bytes == 1_000_000 and (c.hits, c.misses) == (1, 1)
    assert c.give("a", "fit1", got)
    # another fit's items give way to a new fit's
    assert c.give("x", "fit2", Item(2))
    assert c.take("a", "fit1") is None and c.take("b", "fit1") is None
    assert c.take("x", "fit2") is not None


def test_budget_from_the_environment(monkeypatch):
    monkeypatch.setenv(ENV, "0")
    assert budget_bytes() == 0.0
    assert not PartitionCache().give("a", "f", Item(0.001))
    monkeypatch.setenv(ENV, "12.5")
    assert budget_bytes() == 12.5e6
