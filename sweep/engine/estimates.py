"""A sweep's mesh and time-error estimates read per point: what the plan measured
(:mod:`sweep.engine.choices`) applied to any grid point (:mod:`sweep.engine.evaluate`,
:mod:`sweep.engine.fitting`). Imports nothing of the engine: both sides use it.
"""
from __future__ import annotations

import itertools

import numpy as np

#: the order of the time-step check's lattice axes (``_time_samples``), for estimates stored before
#: the lattice carried its 'names' (a stored spec's JSON sorts the keys of 'axes')
_TIME_AXES = ("E", "nu", "C", "C_ela", "C_vis")


def _lattice_names(lat) -> list:
    """The lattice's axes in the order of its flat 'relative' list."""
    if "names" in lat:
        return list(lat["names"])
    axes = lat["axes"]
    if "offset_mm" in axes:       # a mesh lattice: offset, nu, then the marker placements
        return ["offset_mm", "nu"] + [k for k in axes if k not in ("offset_mm", "nu")]
    return [k for k in _TIME_AXES if k in axes] + [k for k in axes if k not in _TIME_AXES]


def lattice_relative(estimate, params, n: int | None = None) -> np.ndarray:
    """Per point (n,): the largest relative error of a mesh or time estimate's lattice nodes
    around each point (the 2^d vertices of its cell), else the estimate's worst overall.
    ``params``: {name: (n,) array} of the points' lattice coordinates (``n`` given where
    ``params`` may be empty: an estimate without a lattice). An axis ``params`` does not give
    (a hypothesis each trial fixes for itself, [trials.N], where the point is a grid point, not
    one trial's run) counts at its worst node."""
    lat = estimate.get("lattice")
    if n is None:
        n = len(next(iter(params.values())))
    if not lat:
        return np.full(n, estimate["relative"])
    names = _lattice_names(lat)
    rel = np.array(lat["relative"], dtype=np.float64).reshape([len(lat["axes"][k]) for k in names])
    missing = [i for i, k in enumerate(names) if k not in params]
    if missing:
        for ax in sorted(missing, reverse=True):      # NaN (a node no case reached) is not a maximum
            rel = np.fmax.reduce(rel, axis=ax)
        names = [k for k in names if k in params]
    bounds = []
    for k in names:
        ax = np.asarray(lat["axes"][k])
        v = np.asarray(params[k], dtype=np.float64)
        hi = np.clip(np.searchsorted(ax, v), 0, ax.size - 1)
        lo = np.clip(hi - 1, 0, ax.size - 1)
        bounds.append((lo, hi))
    out = np.full(n, -np.inf)
    for corner in itertools.product((0, 1), repeat=len(names)):
        idx = tuple(bounds[d][c] for d, c in enumerate(corner))
        out = np.fmax(out, rel[idx])
    return np.where(np.isfinite(out), out, estimate["relative"])
