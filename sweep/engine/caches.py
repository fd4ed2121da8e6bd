"""Every per-process cache of the engine, in one place, each bounded.

A worker process evaluates many chunks of one sweep: what does not change between them (the
parsed scene, an FE problem with its KKT factorization, a marker operator, the mesh check's
per-case errors) is built once and kept here. Each cache is a least-recently-used map bounded
by its number of entries and, for FE problems, by the bytes they hold (a 3D problem's
operators and factorizations are hundreds of MB). :func:`clear_all` empties them (tests,
benchmarks that time a cold start); :func:`describe` says what each holds.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Callable


class BoundedCache:
    """An LRU map of at most ``max_entries`` entries and, with ``size_of``, ``max_bytes``
    bytes. The byte bound is checked at every use: what an entry holds may grow after it is
    stored (a problem's factorizations are made on first use)."""

    def __init__(self, name: str, max_entries: int, max_bytes: int | None = None,
                 size_of: Callable[[object], int] | None = None):
        self.name, self.max_entries, self.max_bytes, self.size_of = name, max_entries, max_bytes, size_of
        self._d: OrderedDict = OrderedDict()
        CACHES[name] = self

    def get(self, key, make: Callable[[], object]):
        """The entry for ``key``, made by ``make()`` the first time (then kept)."""
        if key in self._d:
            self._d.move_to_end(key)
        else:
            self._d[key] = make()
        self._trim()
        return self._d[key]

    def first(self, key) -> bool:
        """True the first time ``key`` is asked for (it is then kept, as an entry of None)."""
        new = key not in self._d
        self.get(key, lambda: None)
        return new

    def _trim(self) -> None:
        while len(self._d) > 1 and (len(self._d) > self.max_entries or (
                self.size_of is not None and self.nbytes() > self.max_bytes)):
            self._d.popitem(last=False)

    def nbytes(self) -> int:
        return sum(self.size_of(v) for v in self._d.values()) if self.size_of else 0

    def clear(self) -> None:
        self._d.clear()

    def __len__(self) -> int:
        return len(self._d)

    def __contains__(self, key) -> bool:
        return key in self._d


#: name -> cache (the BoundedCaches register themselves; functools caches are added below)
CACHES: dict = {}
_FUNCTION_CACHES: dict = {}


def register_function_cache(name: str, fn) -> None:
    """A ``functools.lru_cache``-wrapped function, cleared and described with the others."""
    _FUNCTION_CACHES[name] = fn


def clear_all() -> None:
    for c in CACHES.values():
        c.clear()
    for fn in _FUNCTION_CACHES.values():
        fn.cache_clear()


def describe() -> list:
    """[(name, entries, bound)] of every cache."""
    rows = [(c.name, len(c), c.max_entries) for c in CACHES.values()]
    rows += [(name, fn.cache_info().currsize, fn.cache_info().maxsize) for name, fn in _FUNCTION_CACHES.items()]
    return rows


#: scene digest -> SceneModel (a worker sees one or two scenes; the analyses a few)
SCENES = BoundedCache("scenes", 8)
#: (scene, problem key) -> FE problem with its factorizations (64: a chunk of the MR bar's grid
#: spans its 54 (push depth, bar position) problems; the bytes bound keeps 3D ones few)
PROBLEMS = BoundedCache("problems", 64, max_bytes=2 << 30, size_of=lambda p: p.nbytes())
#: (scene, problem key) -> the exact path's RK4 cross-check of that problem already made in this
#: process (a worker checks each problem once, not once per chunk)
CROSSCHECKED = BoundedCache("cross-checked problems", 4096)
#: (scene, hypotheses, compared markers) -> marker operator (or the ValueError building it gave)
OBSERVATIONS = BoundedCache("observations", 64)
#: the self-weight's static displacement at E = 1 Pa per (scene, problem, nu) (sweep.engine.gravity)
GRAVITY = BoundedCache("self-weight fields", 64)
#: scene digest -> scene source, for the mesh check's per-case cache (keyed by digest)
SOURCES = BoundedCache("scene sources", 256)
