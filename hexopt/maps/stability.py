"""Exact Jacobian of the full-stride Poincare map and its eigenvalues.

The shooting equations of a full stride are ``G(w, s0) = 0`` with ``w`` the node states
and the two stance durations.  Their node block is lower triangular (each node follows
from the previous one), so eliminating the nodes by forward substitution leaves exactly
the two guard equations ``g_L(s0, T_L) = F_jL = 0`` and ``g_R(s0, T_L, T_R) = F_jR = 0``.
The implicit function theorem on them gives dT/ds0 = -(dg/dT)^-1 dg/ds0, and

    d s_end / d s0 = del s_end/del s0 + del s_end/del T . dT/ds0,

which carries the event-time (saltation) correction.  All partial derivatives are exact
derivatives of the discrete RK4 scheme, taken by CasADi's algorithmic differentiation.
The map acts on section coordinates x = (v, delta, theta, omega) (DESIGN.md section 2).
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import product

import casadi as ca
import numpy as np

from hexopt.compiled import LazyFunction
from hexopt.model.dynamics import Model
from hexopt.transcription.periodic import GaitNLP, newton_function
from hexopt.transcription.shooting import StanceGrid, propagate_stance


def section_to_state_sym(x):
    a = x[2] + x[1]
    return ca.vertcat(0, 0, x[2], -x[0] * ca.sin(a), x[0] * ca.cos(a), x[3])


def state_to_section_sym(s):
    heading = ca.atan2(-s[3], s[4])
    return ca.vertcat(ca.sqrt(s[3] ** 2 + s[4] ** 2), heading - s[2], s[2], s[5])


@functools.lru_cache(maxsize=None)
def stride_map_function(mdl: Model, grid_l: StanceGrid, grid_r: StanceGrid) -> ca.Function:
    """``(x[4], T_L, T_R, p, e_L[3], e_R[3]) -> (x_next, DP, guards, dT_dx, s_mid, s_end)``.

    ``e_L``, ``e_R`` are one-hot selectors of the lifting leg of each stance.  ``x_next``
    is the section state after the stride with the given durations, ``guards`` the
    liftoff forces F_jL, F_jR [N] (zero on a consistent stride), ``DP`` the exact
    Jacobian of the Poincare map with the durations implicitly defined by the guards,
    ``s_mid`` and ``s_end`` the full states (6,) at right touchdown and after the stride.
    """
    x, p = ca.MX.sym("x", 4), mdl.layout.sym("p", "MX")
    TL, TR = ca.MX.sym("TL"), ca.MX.sym("TR")
    eL, eR = ca.MX.sym("eL", 3), ca.MX.sym("eR", 3)
    s0 = section_to_state_sym(x)
    nodes_l = propagate_stance(mdl, grid_l, s0, TL, 1.0, p)
    s_mid = nodes_l[:, -1]
    nodes_r = propagate_stance(mdl, grid_r, s_mid, TR, -1.0, p)
    s_end = nodes_r[:, -1]
    gL = ca.dot(eL, mdl.forces(s_mid, TL, s0[:3], 1.0, p))
    gR = ca.dot(eR, mdl.forces(s_end, TR, s_mid[:3], -1.0, p))
    x_next = state_to_section_sym(s_end)
    g = ca.vertcat(gL, gR)
    T = ca.vertcat(TL, TR)
    dT_dx = -ca.solve(ca.jacobian(g, T), ca.jacobian(g, x))
    DP = ca.jacobian(x_next, x) + ca.jacobian(x_next, T) @ dT_dx
    return ca.Function("stride_map", [x, TL, TR, p, eL, eR], [x_next, DP, g, dT_dx, s_mid, s_end],
                       ["x", "TL", "TR", "p", "eL", "eR"],
                       ["x_next", "DP", "guards", "dT_dx", "s_mid", "s_end"])


@functools.lru_cache(maxsize=None)
def stride_map_numeric(mdl: Model, grid_l: StanceGrid, grid_r: StanceGrid) -> LazyFunction:
    """:func:`stride_map_function` for numeric use, compiled to C when worthwhile.

    Same inputs and outputs (about 0.5 ms per call compiled, 7 ms uncompiled); no
    derivatives: build symbolic expressions from :func:`stride_map_function`.
    """
    return LazyFunction(stride_map_function(mdl, grid_l, grid_r))


def precompile(mdl: Model, intervals: int = 40, substeps: int = 1, threads: int = 2,
               nlps=("symmetric",)) -> dict:
    """Compile (or load from the cache) the numeric functions a gait sweep may call.

    That is the condensed Newton function of both formulations and the stride map, for
    every combination of stances with and without the kink node, and the Ipopt NLP of the
    formulations in ``nlps`` (Ipopt is the fallback where Newton fails; compiled, a failed
    200-iteration solve takes a third of the time).  A gait NLP built later for the same
    structure loads its library from the cache at its first Ipopt solve.  Compilation runs
    in ``threads`` parallel gcc processes (cold cache: ~40 s, plus ~30 s per NLP, on 2
    cores).  Returns ``{name: compiled?}``; all False without a compiler.
    """
    jobs = {}
    grid = {k: StanceGrid(intervals, k, substeps) for k in (False, True)}
    for kl, kr in product((False, True), repeat=2):
        jobs[f"stride_map{(kl, kr)}"] = stride_map_numeric(mdl, grid[kl], grid[kr])
        jobs[f"newton_full{(kl, kr)}"] = newton_function(mdl, "full", (grid[kl], grid[kr]))
        if "full" in nlps:
            jobs[f"nlp_full{(kl, kr)}"] = GaitNLP(mdl, "full", (grid[kl], grid[kr]))
    for k in (False, True):
        jobs[f"newton_symmetric{(k,)}"] = newton_function(mdl, "symmetric", (grid[k],))
        if "symmetric" in nlps:
            jobs[f"nlp_symmetric{(k,)}"] = GaitNLP(mdl, "symmetric", (grid[k],))
    with ThreadPoolExecutor(max(1, threads)) as pool:
        done = dict(zip(jobs, pool.map(lambda f: f.compile(), jobs.values())))
    return done


@dataclass(frozen=True)
class Spectrum:
    """Eigen-analysis of the 4x4 Poincare-map Jacobian.

    Attributes
    ----------
    DP : ndarray, shape (4, 4)
        Jacobian in section coordinates (v, delta, theta, omega).
    eigenvalues : ndarray of complex, shape (4,)
        All four; the trivial (heading) one is ``eigenvalues[trivial]``.
    eigenvectors : ndarray, shape (4, 4)
        Columns match ``eigenvalues``.
    trivial : int
        Index of the heading eigenvalue DP[theta, theta].
    invariance_error : float
        max |DP[(v, delta, omega), theta]|, zero by rotation invariance.
    spectral_radius : float
        max |lambda| over the three nontrivial eigenvalues.
    """

    DP: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    trivial: int
    invariance_error: float = 0.0

    @property
    def nontrivial(self):
        return np.delete(self.eigenvalues, self.trivial)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.nontrivial)))

    @property
    def margin(self) -> float:
        """Stability margin 1 - spectral radius."""
        return 1.0 - self.spectral_radius

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def spectrum(DP) -> Spectrum:
    """Eigenvalues of ``DP``: the (v, delta, omega) block's three and the heading one.

    Rotation invariance makes DP block triangular (the theta column of the v, delta and
    omega rows vanishes; ``invariance_error`` reports how well it does), so its spectrum
    is that of the 3x3 block plus DP[theta, theta], which must equal 1.  Taking them apart
    keeps full precision at a pitchfork, where lambda = 1 is double and the eigenvalues of
    the 4x4 matrix lose half their digits.
    """
    DP = np.asarray(DP, float)
    red = [0, 1, 3]
    lam3 = np.linalg.eigvals(DP[np.ix_(red, red)])
    lam = np.r_[lam3, DP[2, 2]].astype(complex)
    order = np.argsort(-np.abs(lam), kind="stable")
    lam = lam[order]
    trivial = int(np.where(order == 3)[0][0])
    lam4, vec4 = np.linalg.eig(DP)  # eigenvectors of the 4x4, matched to the eigenvalues
    vec = np.empty((4, 4), complex)
    h = _heading(vec4)
    vec[:, trivial] = vec4[:, h]
    rest = [i for i in range(4) if i != h]
    for k in (k for k in range(4) if k != trivial):
        j = min(rest, key=lambda i: abs(lam4[i] - lam[k]))
        vec[:, k] = vec4[:, j]
        rest.remove(j)
    return Spectrum(DP, lam, vec, trivial, float(np.max(np.abs(DP[red, 2]))))


def _heading(vec):
    """Index of the eigenvector pointing most along theta."""
    return int(np.argmax(np.abs(vec[2, :]) / np.linalg.norm(vec, axis=0)))
