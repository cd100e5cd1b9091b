"""Sample designs of a parameter scan: grids, scrambled Sobol' sequences, Latin hypercubes,
and Saltelli's design for Sobol' indices.

Every sampler returns points in the unit cube, shape (n, d); :func:`scale` maps them onto
the parameter ranges.  Quasi-random samplers are seeded (``scipy.stats.qmc``), so a scan
file fixes its samples exactly.

Saltelli's design (:func:`saltelli`) is the layout that ``SALib.analyze.sobol`` reads with
``calc_second_order=False``: ``N`` blocks of ``d + 2`` rows, each block ``A_j``,
``AB_j^(1)`` ... ``AB_j^(d)``, ``B_j``, where ``A`` and ``B`` are the two halves of one
scrambled Sobol' sequence of dimension ``2 d`` and ``AB^(i)`` is ``A`` with column ``i``
taken from ``B``.  Every row is uniformly distributed on the cube, so every row is also a
sample of the population.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.stats import qmc

__all__ = ["SAMPLERS", "grid", "sobol", "lhs", "saltelli", "scale", "is_power_of_two"]

SAMPLERS = ("grid", "sobol", "lhs")


def is_power_of_two(n: int) -> bool:
    return n >= 1 and n & (n - 1) == 0


def grid(points_per_axis) -> np.ndarray:
    """Tensor grid on the unit cube, axis ``i`` with ``points_per_axis[i]`` points
    (endpoints included; one point is the centre 0.5).

    Returns
    -------
    ndarray, shape (prod(points_per_axis), d)
        Row major: the last parameter varies fastest.
    """
    axes = [np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5]) for k in points_per_axis]
    return np.array(list(itertools.product(*axes)), float).reshape(-1, len(axes))


def sobol(n: int, d: int, seed: int) -> np.ndarray:
    """First ``n`` points (a power of two) of a scrambled Sobol' sequence in ``d``
    dimensions, shape (n, d)."""
    if not is_power_of_two(n):
        raise ValueError(f"n = {n}: Sobol' points need a power of two (balance properties)")
    return qmc.Sobol(d=d, scramble=True, seed=seed).random_base2(int(math.log2(n)))


def lhs(n: int, d: int, seed: int) -> np.ndarray:
    """``n`` points of a Latin hypercube in ``d`` dimensions, shape (n, d)."""
    return qmc.LatinHypercube(d=d, seed=seed).random(n)


def saltelli(n: int, d: int, seed: int) -> np.ndarray:
    """Saltelli's design for first-order and total Sobol' indices, shape (n (d + 2), d).

    ``n`` base points (a power of two) of one scrambled Sobol' sequence of dimension
    ``2 d``; row ``j (d + 2) + k`` is ``A_j`` (k = 0), ``AB_j^(k)`` (1 <= k <= d) or
    ``B_j`` (k = d + 1), the layout of ``SALib.sample.sobol.sample`` with
    ``calc_second_order=False``.
    """
    base = sobol(n, 2 * d, seed)
    a, b = base[:, :d], base[:, d:]
    out = np.empty((n, d + 2, d))
    out[:, 0] = a
    for i in range(d):
        out[:, i + 1] = a
        out[:, i + 1, i] = b[:, i]
    out[:, d + 1] = b
    return out.reshape(n * (d + 2), d)


def scale(unit: np.ndarray, lower, upper) -> np.ndarray:
    """Map unit-cube points (n, d) onto the box ``lower <= x <= upper`` (d,) each."""
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    return lo + np.asarray(unit, float) * (hi - lo)
