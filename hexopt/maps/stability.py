"""Eigenvalues of the Poincare-map Jacobian, and compiling the functions a sweep calls.

The map and its exact event-corrected Jacobian are built by :mod:`hexopt.maps.poincare`
(half stride, full stride, k strides); :func:`spectrum` takes the 4x4 Jacobian in section
coordinates x = (v, delta, theta, omega) (docs/design.md, "Conventions") apart into the
heading eigenvalue and the three nontrivial ones."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import product

import numpy as np

from hexopt.maps.poincare import full_stride_function, full_stride_numeric
from hexopt.model.dynamics import Model
from hexopt.transcription.periodic import GaitNLP, newton_function
from hexopt.transcription.shooting import StanceGrid


#: The full-stride map under the names the gait solver has always imported; both are
#: :mod:`hexopt.maps.poincare`'s builder.
stride_map_function = full_stride_function
stride_map_numeric = full_stride_numeric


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
