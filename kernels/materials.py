"""The seed paper's three material models as nodal force laws with internal variables.

Every model is written in one form, per Lame part a in {lambda, mu} (the
derivation is in ``docs/three_element_model.md``)::

    internal force   f_int = -sum_a J^a (eta_a v_N + w_a)          (eqs. 10, 13)
    internal ODE     dw_a/dt = -alpha_a w_a + g_a v_N               (eqs. 11-12, 14-15)

with the per-part constants, from the Lame pairs of the spring E (k_a), the
Voigt dashpot C_ela (c1_a) and the series dashpot C_vis (c2_a), eq. (1):

    eta_a   = c1 c2 / (c1 + c2)          damping felt directly by v_N
    alpha_a = k / (c1 + c2)              relaxation rate of w_a
    g_a     = k c2^2 / (c1 + c2)^2       how strongly v_N drives w_a

Special cases: elastic (c1 = 0, c2 = inf): eta = 0, alpha = 0, g = k, so
w_a = k_a u_N and f_int = -K u_N. Maxwell (c1 = 0, c2 = C): eta = 0, alpha = k/C,
g = k, exactly eqs. (10)-(12). Voigt solid (C_vis = inf): eta = c1, alpha = 0,
g = k. Pure flow (E = 0): alpha = g = 0, two dashpots in series.

Units: moduli in Pa, viscosities in Pa s, rates in 1/s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .elements import lame_parameters

MODELS = ("elastic", "maxwell", "three_element")


def _check_nu(name, nu):
    nu = np.asarray(nu, dtype=np.float64)
    if not np.all(np.isfinite(nu)):
        raise ValueError(f"{name} must be finite, got {nu}")
    if np.any(nu >= 0.5):
        raise ValueError(
            f"{name} = {np.max(nu)} >= 0.5: an incompressible material is not supported by this "
            "displacement formulation (lambda -> inf); allowed range is -1 < nu < 0.5"
        )
    if np.any(nu <= -1.0):
        raise ValueError(f"{name} = {np.min(nu)} must be > -1 (allowed range -1 < nu < 0.5)")
    return nu


def _check_modulus(name, val, allow_zero=False, allow_inf=False, unit="Pa"):
    val = np.asarray(val, dtype=np.float64)
    if np.any(np.isnan(val)) or (not allow_inf and np.any(np.isinf(val))):
        raise ValueError(f"{name} must be finite, got {val} {unit}")
    if allow_zero:
        if np.any(val < 0):
            raise ValueError(f"{name} must be >= 0 {unit}, got {np.min(val)}")
    elif np.any(val <= 0):
        raise ValueError(f"{name} must be > 0 {unit}, got {np.min(val)}")
    return val


@dataclass(frozen=True)
class MaterialBatch:
    """Material parameters of ``n_points`` parameter points of one model.

    Attributes (arrays of shape (n_points,))
    ----------
    model : str
        'elastic', 'maxwell' or 'three_element'.
    E : Young's modulus of the spring (Pa).
    C_ela : viscosity of the dashpot parallel to the spring (Pa s); 0 for
        elastic and Maxwell.
    C_vis : viscosity of the series dashpot (Pa s); inf for elastic. For the
        Maxwell model this is its C.
    nu_ela, nu_vis1, nu_vis2 : Poisson ratios of E, C_ela and C_vis.
    """

    model: str
    E: np.ndarray
    C_ela: np.ndarray
    C_vis: np.ndarray
    nu_ela: np.ndarray
    nu_vis1: np.ndarray
    nu_vis2: np.ndarray

    @property
    def n_points(self) -> int:
        return self.E.shape[0]

    def part_coefficients(self):
        """Per-part constants of the unified force law, each (2, n_points): rows (lambda, mu).

        Returns k, eta, alpha, g (see the module docstring), plus c2 (series
        dashpot Lame pair, inf for the elastic model).
        """
        k = np.array(lame_parameters(self.E, self.nu_ela))
        c1 = np.array(lame_parameters(self.C_ela, self.nu_vis1))
        c2 = np.array(lame_parameters(self.C_vis, self.nu_vis2))
        with np.errstate(divide="ignore", invalid="ignore"):
            finite = np.isfinite(c2)
            s = c1 + c2
            # a part with neither stiffness nor viscosity (the lambda part at nu = 0: k = c1 = c2 = 0) carries
            # nothing: rate and gain 0, not 0/0. At nu < 0 the lambda part's Lame pairs are negative, s < 0,
            # and its constants are the same ratios (alpha = k / s > 0 as the mu part's)
            live = finite & (s != 0)
            s_ = np.where(s != 0, s, 1.0)
            eta = np.where(finite, np.where(s != 0, c1 * c2 / s_, 0.0), c1)
            alpha = np.where(live, k / s_, 0.0)
            g = np.where(live, k * (c2 / s_) ** 2, np.where(finite, 0.0, k))
        return k, eta, alpha, g, c2

    def take(self, idx) -> "MaterialBatch":
        idx = np.asarray(idx)
        return MaterialBatch(self.model, *(getattr(self, f)[idx] for f in
                                          ("E", "C_ela", "C_vis", "nu_ela", "nu_vis1", "nu_vis2")))


def material_batch(model: str, E, nu, C_ela=None, C_vis=None, C=None,
                   nu_vis1=None, nu_vis2=None) -> MaterialBatch:
    """Validate and broadcast material parameters into a :class:`MaterialBatch`.

    Parameters
    ----------
    model : {'elastic', 'maxwell', 'three_element'}
    E : float or array
        Young's modulus (Pa). > 0; the three-element model also allows 0
        (pure plastic flow, Section II-c).
    nu : float or array
        Poisson ratio of the spring, -1 < nu < 0.5; also the default Poisson
        ratio of the dashpots (the paper's nu^ela = nu^vis).
    C : float or array
        Maxwell viscosity (Pa s), > 0 (Maxwell only).
    C_ela, C_vis : float or array
        Three-element viscosities (Pa s). C_ela >= 0 (0 reduces to Maxwell),
        C_vis > 0, inf allowed (Voigt solid).
    nu_vis1, nu_vis2 : float or array, optional
        Poisson ratios of C_ela and C_vis (default nu).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    nu = _check_nu("nu", nu)
    nu1 = _check_nu("nu_vis1", nu if nu_vis1 is None else nu_vis1)
    nu2 = _check_nu("nu_vis2", nu if nu_vis2 is None else nu_vis2)
    if model == "elastic":
        E = _check_modulus("E", E)
        C_ela, C_vis = 0.0, np.inf
    elif model == "maxwell":
        E = _check_modulus("E", E)
        if C is None:
            raise ValueError("the Maxwell model needs its viscosity C (Pa s)")
        C_vis = _check_modulus("C", C, unit="Pa s")
        C_ela = 0.0
    else:
        E = _check_modulus("E", E, allow_zero=True)
        if C_ela is None or C_vis is None:
            raise ValueError("the three-element model needs C_ela and C_vis (Pa s)")
        C_ela = _check_modulus("C_ela", C_ela, allow_zero=True, unit="Pa s")
        C_vis = _check_modulus("C_vis", C_vis, allow_inf=True, unit="Pa s")
        if np.any((np.asarray(C_ela) == 0) & (np.asarray(E) == 0)):
            raise ValueError("E = 0 needs C_ela > 0: with both zero the Voigt element carries no load")
        if np.any(np.isinf(C_vis) & (np.asarray(C_ela) == 0)):
            raise ValueError("C_vis = inf with C_ela = 0 is the elastic model: use model='elastic'")
    arrays = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=np.float64))
                                   for a in (E, C_ela, C_vis, nu, nu1, nu2)))
    return MaterialBatch(model, *(np.ascontiguousarray(a) for a in arrays))


def material_faults(model: str, E, nu, C_ela=None, C_vis=None, C=None) -> np.ndarray:
    """(n_points,) bool: the points :func:`material_batch` refuses, found in one array pass.

    For sweeps: mask the faulty points, batch the rest, and ask :func:`material_batch`
    about a faulty point alone for its message. Same rules as :func:`material_batch`
    (dashpot Poisson ratios equal to ``nu``).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    f = lambda x: np.atleast_1d(np.asarray(np.nan if x is None else x, dtype=np.float64))
    E, nu = f(E), f(nu)
    bad = ~np.isfinite(nu) | ~(nu < 0.5) | ~(nu > -1.0) | ~np.isfinite(E)
    if model == "three_element":
        Ce, Cv = f(C_ela), f(C_vis)
        bad = bad | ~(E >= 0) | ~(Ce >= 0) | ~np.isfinite(Ce) | np.isnan(Cv) | ~(Cv > 0) \
            | ((Ce == 0) & (E == 0)) | (np.isinf(Cv) & (Ce == 0))
    else:
        bad = bad | ~(E > 0)
        if model == "maxwell":
            Cm = f(C)
            bad = bad | ~np.isfinite(Cm) | ~(Cm > 0)
    return bad


def creep_compliance(model: str, t, E, C_ela=0.0, C_vis=np.inf):
    """One-dimensional creep compliance J(t) (1/Pa) of each model, t >= 0 (s).

    elastic 1/E; Maxwell 1/E + t/C (pass C as C_vis); three-element
    (1/E)(1 - exp(-E t / C_ela)) + t / C_vis, with the limits E -> 0
    (t / C_ela + t / C_vis) and C_ela -> 0 (Maxwell).
    """
    t = np.asarray(t, dtype=np.float64)
    E, C_ela, C_vis = (np.asarray(x, dtype=np.float64) for x in (E, C_ela, C_vis))
    if model == "elastic":
        return np.broadcast_to(1.0 / E, np.broadcast(t, E).shape).copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        flow = np.where(np.isfinite(C_vis), t / C_vis, 0.0)
        if model == "maxwell":
            return 1.0 / E + flow
        voigt = np.where(E == 0, t / np.where(C_ela > 0, C_ela, 1.0),
                         np.where(C_ela == 0, 1.0 / np.where(E > 0, E, 1.0),
                                  -np.expm1(-E * t / np.where(C_ela > 0, C_ela, 1.0)) / np.where(E > 0, E, 1.0)))
    return voigt + flow
