"""A worker's cache of decoded partitions for the fleet fit (:mod:`starcal.workflows.fleet`),
within a stated memory budget.

Every evaluation of the distributed fit needs a partition's rows as a
:class:`~starcal.sky.problem.SkyProblem` (its unit vectors, weights, observed centroids and
the compiled pass's scratch).  Rebuilding it from Parquet each time took half of an
evaluation (10⁶ rows: 0.2 s of 0.4 s, profiled: the row group's decoding, the unit vectors,
the problem's per-image names); the problem depends only on the partition, its start rotations
and the fit's spec, all fixed during a fit, so a worker keeps it.

Policy: a problem is kept where it fits within the worker's budget
(``STARCAL_FLEET_CACHE_MB`` in the worker's environment, default :data:`DEFAULT_BUDGET_MB`;
0 keeps nothing); a full cache admits no more (a fit visits its partitions in the same order
at every step, where evicting the least recently used would evict each one just before it is
needed again: no hits at all), except that entries of other fits go first.  So a worker's
memory is bounded by the budget plus one partition, whatever the data set's size; where the
budget holds all of a worker's partitions, no evaluation reads Parquet again.

Not memory-mapping: the reading is Parquet's decoding (and the problem's own set-up), not I/O.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from typing import Any, Callable, Hashable

import numpy as np

#: The cache's budget per worker process, MB, where ``STARCAL_FLEET_CACHE_MB`` is not set:
#: about three partitions of 10⁶ stars (a 7-parameter problem with its scratch: ~330 MB).
DEFAULT_BUDGET_MB = 1024.0
ENV = "STARCAL_FLEET_CACHE_MB"


def budget_bytes() -> float:
    """This process's budget, bytes (``STARCAL_FLEET_CACHE_MB``, else the default)."""
    v = os.environ.get(ENV, "").strip()
    try:
        mb = float(v) if v else DEFAULT_BUDGET_MB
    except ValueError:
        mb = DEFAULT_BUDGET_MB
    return max(mb, 0.0) * 1e6


def nbytes(obj: Any) -> int:
    """The arrays an object holds, bytes: its attributes', their attributes' and short tuples'
    (a problem, its matches and its scratch)."""
    seen: set[int] = set()

    def size(o, depth: int) -> int:
        if id(o) in seen:
            return 0
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            return o.nbytes if o.base is None or id(o.base) not in seen else 0
        if depth == 0:
            return 0
        if isinstance(o, (tuple, list)):
            # short ones only (scratch arrays): not the per-image names (10⁵ strings: 0.5 s)
            return sum(size(v, depth - 1) for v in o) if len(o) <= 16 else 0
        d = getattr(o, "__dict__", None)
        return sum(size(v, depth - 1) for v in d.values()) if d else 0

    return size(obj, 3)


class PartitionCache:
    """Built partitions by key, within a byte budget (module docstring).

    A task takes its partition out (:meth:`take`) and gives it back after use (:meth:`give`),
    so that two threads never share one problem's scratch.
    """

    def __init__(self, budget: Callable[[], float] = budget_bytes):
        self._budget = budget
        self._items: OrderedDict[Hashable, tuple[Any, int, Hashable]] = OrderedDict()
        self._used = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    @property
    def used_bytes(self) -> int:
        return self._used

    def take(self, key: Hashable, fit: Hashable):
        """The item of ``key`` (removed until :meth:`give`), or None."""
        with self._lock:
            got = self._items.pop((fit, key), None)
            if got is None:
                self.misses += 1
                return None
            self.hits += 1
            self._used -= got[1]
            return got[0]

    def give(self, key: Hashable, fit: Hashable, item: Any) -> bool:
        """Keep ``item`` where it fits the budget (evicting other fits' items first); whether
        it was kept."""
        n = nbytes(item)
        budget = self._budget()
        with self._lock:
            for k in [k for k, v in self._items.items() if v[2] != fit]:
                if self._used + n <= budget:
                    break
                self._used -= self._items.pop(k)[1]
            if self._used + n > budget:
                return False
            self._items[(fit, key)] = (item, n, fit)
            self._used += n
            return True

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._used = 0


#: This process's cache (each Dask worker process has its own).
CACHE = PartitionCache()

__all__ = ["CACHE", "DEFAULT_BUDGET_MB", "ENV", "PartitionCache", "budget_bytes", "nbytes"]
