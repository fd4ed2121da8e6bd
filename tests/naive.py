"""Slow, literal references for the fast kernels (STUMPY's tests/naive.py idea).

``connection_matrices_literal`` writes the seed paper's eqs. (3)-(4) out term by
term with its A, B, C blocks (the printed subscripts ``A_{k,i;i,j,k}`` etc. are
typos for ``A_{k,i;j,k}``: each block row pairs the edge opposite one vertex
with the edges opposite each vertex in turn).
"""
import numpy as np


def _A(P, i, j, l, m):
    (xi_i, eta_i), (xi_j, eta_j), (xi_l, eta_l), (xi_m, eta_m) = P[i], P[j], P[l], P[m]
    return np.array([[(eta_i - eta_j) * (eta_l - eta_m), -(eta_i - eta_j) * (xi_l - xi_m)],
                     [-(xi_i - xi_j) * (eta_l - eta_m), (xi_i - xi_j) * (xi_l - xi_m)]])


def _B(P, i, j, l, m):
    (xi_i, eta_i), (xi_j, eta_j), (xi_l, eta_l), (xi_m, eta_m) = P[i], P[j], P[l], P[m]
    return np.array([[(eta_i - eta_j) * (eta_l - eta_m), 0.0],
                     [0.0, (xi_i - xi_j) * (xi_l - xi_m)]])


def _C(P, i, j, l, m):
    (xi_i, eta_i), (xi_j, eta_j), (xi_l, eta_l), (xi_m, eta_m) = P[i], P[j], P[l], P[m]
    return np.array([[(xi_i - xi_j) * (xi_l - xi_m), -(xi_i - xi_j) * (eta_l - eta_m)],
                     [-(eta_i - eta_j) * (xi_l - xi_m), (eta_i - eta_j) * (eta_l - eta_m)]])


def connection_matrices_literal(P, h):
    """J_p^lambda, J_p^mu (6, 6) of one triangle P (3, 2) [P_i, P_j, P_k], eqs. (3)-(4)."""
    i, j, k = 0, 1, 2
    S = 0.5 * ((P[j, 0] - P[i, 0]) * (P[k, 1] - P[i, 1]) - (P[k, 0] - P[i, 0]) * (P[j, 1] - P[i, 1]))
    pairs = [(j, k), (k, i), (i, j)]
    Jl = np.zeros((6, 6))
    Jm = np.zeros((6, 6))
    for a, (p1, p2) in enumerate(pairs):
        for b, (q1, q2) in enumerate(pairs):
            Jl[2 * a:2 * a + 2, 2 * b:2 * b + 2] = _A(P, p1, p2, q1, q2)
            Jm[2 * a:2 * a + 2, 2 * b:2 * b + 2] = 2 * _B(P, p1, p2, q1, q2) + _C(P, p1, p2, q1, q2)
    return h / (4 * S) * Jl, h / (4 * S) * Jm


def rk4_plain(f, y0, t0, dt, n):
    """Plain RK4 on a dense linear/nonlinear ODE y' = f(t, y)."""
    y = np.array(y0, dtype=float)
    t = t0
    for _ in range(n):
        k1 = f(t, y)
        k2 = f(t + dt / 2, y + dt / 2 * k1)
        k3 = f(t + dt / 2, y + dt / 2 * k2)
        k4 = f(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return y
