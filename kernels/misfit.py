"""Marker misfit per compared marker column: one fused pass over a batch's simulated marker
displacements against the measured ones.

A sweep's chunk holds tens of thousands of points; every target's RMS and max error (a trial,
both trials, a published subset) are sums over some of the same marker columns. Reducing each
column once (sum of squared residuals, the count of readings, the largest |residual|, over
states and x/y) lets every target be combined from (n, k) arrays instead of re-reading the
(n, n_states, n_markers, 2) residuals per target: on the ultrasonic 65,536-point chunks NumPy
spent 85 ms per chunk on that, most of the exact path's per-point cost after the solve.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def marker_misfit(disp, measured, cols, sq, count, largest):
    """Per point and compared column: the sum of squared residuals, the readings, the largest
    |residual| (missing readings, NaN, skipped).

    disp : (n, n_states, n_markers, 2) float64, simulated marker displacements (any unit)
    measured : (n_states, n_markers, 2) float64, the measured ones (NaN where not read)
    cols : (k,) int64, the marker columns reduced
    sq, count, largest : (k, n) float64 outputs, a column's points contiguous (count 0: no
    reading, its ``sq`` and ``largest`` 0)
    """
    n, n_states = disp.shape[0], disp.shape[1]
    for i in range(n):
        for j in range(cols.size):
            c = cols[j]
            s = 0.0
            m = 0
            a = 0.0
            for t in range(n_states):
                for x in range(2):
                    r = disp[i, t, c, x] - measured[t, c, x]
                    if np.isfinite(r):
                        s += r * r
                        m += 1
                        if abs(r) > a:
                            a = abs(r)
            sq[j, i] = s
            count[j, i] = m
            largest[j, i] = a
