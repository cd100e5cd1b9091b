"""Basins of attraction of a gait, measured by simulation.

A gait with fixed point x* = (v*, delta*, theta*, omega*) at left touchdown is kicked in
one or two of its section coordinates (v [m/s], delta [rad], omega [rad/s]; theta is the
neutral heading and is never kicked) and simulated stride by stride with the
event-detecting simulator (:func:`hexopt.sim.verify.compiled_simulator`, the scipy one where
no compiler exists).  The kick *returns* when, at some left touchdown k = 1 ... N,

    d_k = max(|v_k - v*| / v*, |delta_k - delta*| / (1 rad), |omega_k - omega*| / (1 rad/s))

is below ``tolerance``.  It does not return when N strides pass without that, when a stance
finds no liftoff, or when the speed leaves (0, 10 v*).

Extents: along each coordinate and sign, 16 evenly spaced kicks up to ``max_kick`` find the
first kick that does not return; bisection between it and the last one that does gives the
boundary to ``max_kick / 16 * 2^-steps``.  The basin along a ray can have holes beyond
that first boundary (the slices show them); the extent is the first boundary.  With the
linear decay rate rho per stride, a kick of size e needs about log(tol/e) / log(rho)
strides, so for N strides the extent is at most about tol / rho^N: near a bifurcation
(rho -> 1) the basin measured in N strides shrinks to tol even where the gait is still
attracting, and the finite-time basin is the honest quantity to report.

>>> b = gait_basin(gait, BasinSpec(strides=100))      # doctest: +SKIP
>>> b.extents["omega"]                                # doctest: +SKIP
(-3.1, 2.9)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexopt.interrupt import check as check_interrupt
from hexopt.results.records import BasinRecord
from hexopt.sim.simulator import Simulator, section_to_state, state_to_section
from hexopt.sim.verify import compiled_simulator

__all__ = ["COORDINATES", "UNITS", "BasinSpec", "Basin", "gait_basin", "strides_to_return",
           "kicked_section", "figure_kicks", "basin_simulator", "basin_pieces",
           "measure_piece", "assemble"]

#: Kickable section coordinates and their index in x = (v, delta, theta, omega).
COORDINATES = {"v": 0, "delta": 1, "omega": 3}
UNITS = {"v": "m/s", "delta": "rad", "omega": "rad/s"}
#: Coarse kicks per ray before the bisection.
COARSE = 16


@dataclass(frozen=True)
class BasinSpec:
    """What to measure (see the module docstring).

    Attributes
    ----------
    strides : int
        N, strides within which the gait must return.
    tolerance : float
        Return threshold on d_k [-].
    max_kick : dict
        Coordinate -> largest kick searched, each sign [m/s, rad, rad/s].
    bisection_steps : int
    grid : int
        Points per axis of each slice.
    slices : tuple of (str, str)
        (x, y) coordinate pairs of the 2-D slices.
    """

    strides: int = 100
    tolerance: float = 1e-3
    max_kick: dict = field(default_factory=lambda: {"v": 0.2, "delta": 1.5, "omega": 30.0})
    bisection_steps: int = 30
    grid: int = 21
    slices: tuple = (("delta", "omega"), ("v", "delta"))

    def __post_init__(self):
        if int(self.strides) != self.strides or self.strides < 1:
            raise ValueError(f"strides = {self.strides!r}: a whole number >= 1")
        if not self.tolerance > 0:
            raise ValueError(f"tolerance = {self.tolerance!r}: > 0")
        for c in COORDINATES:
            if not self.max_kick.get(c, 0) > 0:
                raise ValueError(f"max_kick[{c!r}] = {self.max_kick.get(c)!r}: > 0")
        for pair in self.slices:
            if len(pair) != 2 or pair[0] == pair[1] or not set(pair) <= set(COORDINATES):
                raise ValueError(f"slice {pair!r}: two different coordinates of {tuple(COORDINATES)}")


@dataclass(frozen=True)
class Basin:
    """A measured basin.

    Attributes
    ----------
    spec : BasinSpec
    fixed_point : ndarray, shape (4,)
    extents : dict
        Coordinate -> (largest returning negative kick, largest returning positive kick)
        [m/s, rad, rad/s]; None where no kick up to ``max_kick`` failed.
    brackets : dict
        Coordinate -> {"minus": (inside, outside), "plus": (...)}; outside None if
        nothing failed.
    slices : list of dict
        ``x``, ``y``, ``x_values``, ``y_values``, ``returns`` (bool, rows over y),
        ``strides_to_return`` (int or None).
    simulations : int
        Kicked simulations run.
    """

    spec: BasinSpec
    fixed_point: np.ndarray
    extents: dict
    brackets: dict
    slices: list
    simulations: int = 0

    def record(self) -> BasinRecord:
        """The gait's ``basin`` entry of ``solution.json``."""
        s = self.spec
        return BasinRecord(
            strides=int(s.strides), tolerance=float(s.tolerance),
            scales={"v": float(self.fixed_point[0]), "delta": 1.0, "omega": 1.0},
            extents={c: {"minus": lo, "plus": hi} for c, (lo, hi) in self.extents.items()},
            brackets={c: {k: list(v) for k, v in b.items()} for c, b in self.brackets.items()},
            max_kick={c: float(v) for c, v in s.max_kick.items()},
            slices=tuple(self.slices),
            message=f"{self.simulations} kicked simulations of up to {s.strides} strides")


def basin_simulator(params, design):
    """The compiled simulator of the paper's model at ``design`` (scipy's without a compiler)."""
    sim = Simulator(params, design)
    return compiled_simulator(sim) or sim


def kicked_section(x_star, kick: dict) -> np.ndarray:
    """x* with ``kick`` (coordinate -> added value [SI]) added."""
    x = np.array(x_star, float)
    for c, dv in kick.items():
        x[COORDINATES[c]] += dv
    return x


def _distance(x, x_star) -> float:
    ddelta = (x[1] - x_star[1] + math.pi) % (2 * math.pi) - math.pi
    return max(abs(x[0] - x_star[0]) / x_star[0], abs(ddelta), abs(x[3] - x_star[3]))


def strides_to_return(sim, x_star, kick: dict, strides: int, tolerance: float):
    """Strides after which the kicked gait is back within ``tolerance``, or None.

    Parameters
    ----------
    sim : Simulator or CompiledSimulator
    x_star : array_like, shape (4,)
        The gait's fixed point.
    kick : dict
        Coordinate -> kick [m/s, rad, rad/s].
    strides, tolerance : see :class:`BasinSpec`.
    """
    x_star = np.asarray(x_star, float)
    x = kicked_section(x_star, kick)
    if not 0 < x[0] < 10 * x_star[0]:
        return None
    s = section_to_state(x)
    for k in range(1, strides + 1):
        try:
            for sigma in (1, -1):
                s = sim.stance(s, sigma).s1
        except RuntimeError:  # no liftoff (or Ctrl-C inside CasADi)
            check_interrupt()
            return None
        xk = state_to_section(s)
        if not (np.all(np.isfinite(xk)) and 0 < xk[0] < 10 * x_star[0]):
            return None
        if _distance(xk, x_star) < tolerance:
            return k
        s = section_to_state(xk)  # back to the origin (translation invariance)
    return None


def _ray(sim, x_star, coord, sign, spec, count):
    top = spec.max_kick[coord]
    back = lambda a: strides_to_return(sim, x_star, {coord: sign * a}, spec.strides,
                                       spec.tolerance) is not None
    inside, outside = 0.0, None
    for j in range(1, COARSE + 1):
        a = top * j / COARSE
        count[0] += 1
        if back(a):
            inside = a
        else:
            outside = a
            break
    if outside is None:
        return None, (sign * inside, None)
    for _ in range(spec.bisection_steps):
        mid = 0.5 * (inside + outside)
        count[0] += 1
        if back(mid):
            inside = mid
        else:
            outside = mid
    return sign * inside, (sign * inside, sign * outside)


def _slice(sim, x_star, cx, cy, spec, count):
    xs = np.linspace(-spec.max_kick[cx], spec.max_kick[cx], spec.grid)
    ys = np.linspace(-spec.max_kick[cy], spec.max_kick[cy], spec.grid)
    n = [[None] * len(xs) for _ in ys]
    for i, dy in enumerate(ys):
        for j, dx in enumerate(xs):
            count[0] += 1
            n[i][j] = strides_to_return(sim, x_star, {cx: float(dx), cy: float(dy)},
                                        spec.strides, spec.tolerance)
    return {"x": cx, "y": cy, "x_values": [float(v) for v in xs],
            "y_values": [float(v) for v in ys],
            "returns": [[k is not None for k in row] for row in n],
            "strides_to_return": n}


def basin_pieces(spec: BasinSpec) -> list[tuple]:
    """The independent pieces of a basin measurement, in the order :func:`assemble` takes.

    ``("ray", coordinate, sign)`` for each coordinate and sign (-1.0 first), then
    ``("slice", x, y)`` for each slice.  Each piece needs only the simulator, x* and
    ``spec`` (:func:`measure_piece`), so pieces can run in other processes.
    """
    rays = [("ray", c, sign) for c in COORDINATES for sign in (-1.0, 1.0)]
    return rays + [("slice", cx, cy) for cx, cy in spec.slices]


def measure_piece(sim, x_star, piece: tuple, spec: BasinSpec) -> tuple:
    """One piece of :func:`basin_pieces`: ``(result, simulations run)``.

    A ray's result is ``(extent, bracket)``, a slice's its dict (:class:`Basin`).
    """
    count = [0]
    x_star = np.asarray(x_star, float)
    if piece[0] == "ray":
        out = _ray(sim, x_star, piece[1], piece[2], spec, count)
    elif piece[0] == "slice":
        out = _slice(sim, x_star, piece[1], piece[2], spec, count)
    else:
        raise ValueError(f"basin piece {piece!r}: 'ray' or 'slice'")
    return out, count[0]


def assemble(spec: BasinSpec, x_star, results: list, counts: list) -> Basin:
    """The :class:`Basin` from the measured pieces (in :func:`basin_pieces` order)."""
    pieces = basin_pieces(spec)
    if len(results) != len(pieces) or len(counts) != len(pieces):
        raise ValueError(f"{len(results)} results for {len(pieces)} basin pieces")
    extents, brackets, slices = {}, {}, []
    rays = {(pc[1], pc[2]): r for pc, r in zip(pieces, results) if pc[0] == "ray"}
    for c in COORDINATES:
        (lo, blo), (hi, bhi) = rays[(c, -1.0)], rays[(c, 1.0)]
        extents[c], brackets[c] = (lo, hi), {"minus": blo, "plus": bhi}
    slices = [r for pc, r in zip(pieces, results) if pc[0] == "slice"]
    return Basin(spec, np.asarray(x_star, float), extents, brackets, slices, int(sum(counts)))


def gait_basin(gait, spec: BasinSpec | None = None, sim=None, progress=None) -> Basin:
    """Measure the basin of ``gait`` (a verified Gait or GaitRecord with its params/design).

    Parameters
    ----------
    gait : Gait
    spec : BasinSpec, optional
    sim : simulator, optional
        Default :func:`basin_simulator` of the gait's params and design.
    progress : callable, optional
        ``progress(done, total)`` after each piece (ray or slice).
    """
    spec = spec or BasinSpec()
    if not gait.success:
        raise ValueError("a basin needs a found gait")
    sim = sim or basin_simulator(gait.params, gait.design)
    x_star = np.asarray(gait.fixed_point, float)
    pieces = basin_pieces(spec)
    results, counts = [], []
    for done, piece in enumerate(pieces, 1):
        out, n = measure_piece(sim, x_star, piece, spec)
        results.append(out)
        counts.append(n)
        if progress:
            progress(done, len(pieces))
    return assemble(spec, x_star, results, counts)


def figure_kicks(gait, factor: float = 2.0) -> dict:
    """The kicks of Figs. 9-10 in section coordinates: the touchdown theta or xdot times
    ``factor`` (``hexopt.paper.simulation_figures``), as coordinate -> change [SI].

    Doubling theta at fixed velocity turns delta by -theta*; doubling xdot changes v and
    delta; neither changes omega.
    """
    x_star = np.asarray(gait.fixed_point, float)
    s = section_to_state(x_star)
    out = {}
    for name, idx in (("Fig. 9 (theta x2)", 2), ("Fig. 10 (xdot x2)", 3)):
        k = s.copy()
        k[idx] *= factor
        x = state_to_section(k)
        out[name] = {"v": float(x[0] - x_star[0]),
                     "delta": float((x[1] - x_star[1] + math.pi) % (2 * math.pi) - math.pi),
                     "omega": float(x[3] - x_star[3])}
    return out
