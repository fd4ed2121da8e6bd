"""The object's own weight (``[object] gravity = true``): what it does after frame 0.

Marker displacements are measured from frame 0, and with ``gravity = true`` frame 0 is the
object's rest state under its own weight (density x :data:`G` along -y, acting since long
before frame 0, or since ``rested_s`` before it). The models are linear, so the response is the
sum of the weight's and the scene's loads' (indenters pushing relative to that rest state):

* a linear elastic object at rest under its weight stays there: with supports that never change
  (the engine's never do), the weight moves no marker after frame 0 and adds nothing to an
  indenter's force. ``gravity`` changes no number of an elastic fit;
* a flowing material (Maxwell; three-element with a finite C_vis) keeps creeping. With one
  Poisson ratio for spring and dashpots the weight's stress is the elastic one at every instant
  (correspondence principle, kernels/exact.py), so its displacement is u1 J(t) for a weight
  acting since t = 0, u1 the static displacement under the weight at E = 1 Pa and J the 1D creep
  compliance. Since T = ``rested_s`` before frame 0, the markers move by

      u1 (J(T + t) - J(T))     after frame 0,

  and for a long rest (the default, T -> inf) every retarded (Kelvin) strain has settled and the
  series dashpot flows at its steady rate: u1 t / C_vis (t / C for Maxwell). This drift is added to
  the simulated markers on every integration path.

Where an indenter or a rigid punch holds part of the surface while such a material creeps under
its weight, the two do not superpose (the constraint's reaction would carry part of the weight's
creep); the engine refuses that case (:func:`refusal`) rather than leave the weight out silently.
"""
from __future__ import annotations

import numpy as np

from kernels import creep_compliance

from . import caches

#: standard gravity (m/s^2)
G = 9.81


def applies(scene) -> bool:
    """Does the scene apply its own weight ([object] gravity = true)?"""
    return bool(scene.obj.get("gravity"))


def flows(model: str) -> bool:
    """Does the model creep without bound under a constant load (a series dashpot)?"""
    return model in ("maxwell", "three_element")


def refusal(scene, problem, model: str) -> str:
    """'' where the weight's effect has the closed form here, else why not (a flowing material
    under an indenter or punch: constraints beyond the supports)."""
    if not applies(scene) or not flows(model):
        return ""
    supports = len(scene.scene.supports)
    held = sorted({g.name for _, cs in problem.schedule.phases for g in cs.groups[supports:]})
    if held:
        what = ", ".join(repr(n[len("load "):]) if n.startswith("load ") else n for n in held)
        return (f"gravity = true with a flowing material ({model}) and loads that hold part of the surface "
                f"(loads {what}: an indenter, a punch or a pushed node): the creep under the object's own weight and "
                "what they hold do not superpose, and the engine does not model them together; set gravity = false "
                "(the weight left out: docs/scenes.md#the-objects-own-weight), or use the elastic model")
    return ""


def unit_field(scene, problem, nu: float, observe, key) -> np.ndarray:
    """The observed static displacement (n_obs,) m under the object's own weight at E = 1 Pa (spring
    and dashpots of Poisson ratio ``nu``), the supports of the problem's first phase holding it;
    cached per ``key`` (the problem's identity: its scene's problem key) and nu."""
    from kernels.problem import _ratio

    def make():
        lam1 = nu / ((1 + nu) * (1 - 2 * nu))
        mu1 = 1.0 / (2 * (1 + nu))
        d = problem.mesh.dim
        f = np.zeros(problem.mesh.n_dofs)
        f[1::d] = -G * problem.mass[1::d]            # consistent for linear elements: the lumped mass x g
        kkt = problem.static_kkt(0, _ratio(lam1, mu1))
        u, _ = kkt.solve(f[:, None], np.zeros((problem.schedule.phases[0][1].n_constraints, 1)), scale=mu1)
        return u[:, 0]

    u = caches.GRAVITY.get((scene.digest, key, float(nu)), make)
    return u if observe is None else observe @ u


def time_factor(scene, model: str, t, E, C_ela, C_vis) -> np.ndarray:
    """(n_t, P): J(T + t) - J(T) (1/Pa), T = rested_s, or its limit t / C_vis for a long rest;
    0 for an elastic material."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    E, C_ela, C_vis = (np.atleast_1d(np.asarray(x, dtype=np.float64))[None, :] for x in (E, C_ela, C_vis))
    if not flows(model):
        return np.zeros((t.shape[0], E.shape[1]))
    T = scene.obj.get("rested_s")
    if T is None:
        with np.errstate(divide="ignore"):
            return np.where(np.isfinite(C_vis), t / C_vis, 0.0) * np.ones_like(E)
    return creep_compliance(model, T + t, E, C_ela, C_vis) - creep_compliance(model, T + 0 * t, E, C_ela, C_vis)


def reason(scene, model: str) -> str:
    """What the engine assumes about the object's weight, for the plan and the result file."""
    if not applies(scene):
        return ("not applied (gravity = false): the object's mass sets its inertia only; with supports that never "
                "change a linear elastic model's markers move the same with it, a flowing material's creep under "
                "its own weight after frame 0 is left out")
    T = scene.obj.get("rested_s")
    rest = (f"since {T:g} s before frame 0" if T is not None else
            "since long before frame 0 (every retarded strain settled: a flowing material creeps at its steady rate)")
    if not flows(model):
        return (f"applied {rest}; frame 0 is its rest state, and an elastic object stays there: the weight moves no "
                "marker after frame 0 and adds nothing to a force")
    return (f"applied {rest}; frame 0 is its rest state, and the {model} material keeps creeping under it: the "
            "markers drift by u1 (J(T + t) - J(T)) after frame 0 (u1 the static field at E = 1 Pa, J the creep "
            "compliance), added on every path")
