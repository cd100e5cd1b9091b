"""Periodic orbits of several strides (period-k gaits), solved and checked like gaits.

Between protocol I's circling families the straight gait is unstable and no period-1
circling gait exists (:mod:`hexopt.analysis.circling_search`); what the simulation settles to
there is a period-3 orbit whose stances lift different legs, some after the kink.  This
module solves such an orbit exactly: the ``full`` shooting equations of
:func:`~hexopt.transcription.periodic.condensed_function` over 2k stances (left, right, ...,
the liftoff leg and kink node of each stance taken from a simulated seed), solved by
Newton's method with the exact Jacobian, with theta0 = 0 as gauge.  The exact Jacobian of
the k-stride map, event times included, is that of the 2k stances
(:func:`~hexopt.maps.poincare.map_numeric`), and the
result is checked against the independent event-detecting simulation: return to the
start, the same legs and durations, and a finite-difference Jacobian of the simulated
k-stride map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexopt.analysis.gait import SolverOptions
from hexopt.maps.poincare import map_numeric
from hexopt.maps.stability import Spectrum, spectrum
from hexopt.sim.verify import compiled_simulator
from hexopt.model.dynamics import model
from hexopt.numerics.newton import Converged, Outcome, newton
from hexopt.params import Design, Params
from hexopt.sim.simulator import Simulator, section_to_state, state_to_section
from hexopt.transcription.periodic import newton_function
from hexopt.transcription.shooting import StanceGrid


@dataclass
class PeriodicOrbit:
    """A period-k gait: k strides (2k stances) that repeat up to a rotation.

    Attributes
    ----------
    design : Design
    success : bool
        Newton converged, every other force stayed >= 0, and the simulation agreed.
    message : str
    strides : int
        k.
    section_states : ndarray, shape (k, 4)
        (v [m/s], delta [rad], theta [rad], omega [rad/s]) at each left touchdown.
    durations : ndarray, shape (2k,)
        Stance durations [s].
    liftoff_legs : list of int
        Leg (1-6) lifting at the end of each stance.
    delta_theta : float
        Heading change over the k strides [rad].
    mean_speed : float
        Displacement over the period / its duration [m/s].
    spectrum : Spectrum or None
        Of the exact k-stride map Jacobian.
    verification : dict
        ``return_error``, ``duration_error`` [s], ``legs_match``, ``jacobian_fd_error``.
    """

    design: Design
    success: bool
    message: str
    strides: int
    section_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    durations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    liftoff_legs: list = field(default_factory=list)
    delta_theta: float = float("nan")
    mean_speed: float = float("nan")
    spectrum: Spectrum | None = None
    verification: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        sp = self.spectrum
        return {"V_des": self.design.V_des, "f_hz": self.design.f_hz, "symmetric": False,
                "success": self.success, "message": self.message, "period_strides": self.strides,
                "section_states": self.section_states.tolist(),
                "stance_durations": self.durations.tolist(), "liftoff_legs": self.liftoff_legs,
                "delta_theta_per_period": self.delta_theta,
                "delta_theta_per_stride": self.delta_theta / self.strides,
                "mean_speed": self.mean_speed,
                "eigenvalues": [] if sp is None else [[z.real, z.imag] for z in sp.eigenvalues],
                "spectral_radius": None if sp is None else sp.spectral_radius,
                "stable": None if sp is None else bool(sp.stable),
                "verification": self.verification,
                "units": {"section_states": "(m/s, rad, rad, rad/s)", "stance_durations": "s",
                          "delta_theta_per_period": "rad", "mean_speed": "m/s"}}


def solve_orbit(params: Params, design: Design, s0, durations, legs,
                options: SolverOptions | None = None, tol: float = 1e-11,
                max_iter: int = 30) -> PeriodicOrbit:
    """Solve the period-k orbit seeded by a simulated touchdown state and its stances.

    Parameters
    ----------
    s0 : array_like, shape (6,)
        Left touchdown state of the seed (position and heading are dropped: gauge).
    durations : sequence of float, length 2k
        Seed stance durations [s]; a stance longer than pi/Omega gets a kink node.
    legs : sequence of int, length 2k
        Lifting leg (1-6) of each stance, alternating left (1-3) and right (4-6).
    options : SolverOptions, optional
        ``intervals`` and ``substeps`` of the shooting grids.
    """
    opts = options or SolverOptions()
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    half = math.pi / design.omega
    k = len(durations) // 2
    if len(durations) != 2 * k or len(legs) != 2 * k or k == 0:
        raise ValueError("durations and legs must list 2k stances, left first")
    grids = tuple(StanceGrid(opts.intervals, T > half, opts.substeps) for T in durations)
    fn = newton_function(mdl, "full", grids)
    e = np.zeros(3 * 2 * k)
    for i, leg in enumerate(legs):
        e[3 * i + (leg - 1) % 3] = 1.0
    x = state_to_section(np.asarray(s0, float))
    z = np.r_[section_to_state(np.r_[x[:2], 0.0, x[3]])[3:], durations]
    fail = PeriodicOrbit(design, False, "", k)

    def system(zz):
        r, J, nodes, F = (np.asarray(a) for a in fn(zz, p, e))
        return r.ravel(), J, (nodes, F)

    sol = newton(system, z, tol=tol, max_iter=max_iter, stop=Converged.RESIDUAL)
    if sol.outcome is Outcome.NOT_FINITE:
        fail.message = "Newton left the model's domain"
        return fail
    if sol.outcome is Outcome.SINGULAR:
        fail.message = "Newton stopped at a singular Jacobian"
        return fail
    if not sol.converged:
        fail.message = f"Newton did not converge in {max_iter} iterations (|r| = {sol.residual_norm:.1e})"
        return fail
    z, (nodes, F) = sol.z, sol.aux
    T = z[3:]
    if np.any(T <= 0) or any((t > half) != g.kink for t, g in zip(T, grids)):
        fail.message = "a stance moved across pi/Omega: the seed's kink nodes do not fit"
        return fail
    if _other_forces_negative(F, grids, legs):
        fail.message = "another leg's force goes negative before liftoff"
        return fail
    return _analyse(params, design, mdl, p, grids, z, nodes, legs, e)


def _other_forces_negative(F, grids, legs, tol=1e-9) -> bool:
    """Whether a non-lifting leg's force is negative anywhere (the liftoff leg is wrong)."""
    col = 0
    for g, leg in zip(grids, legs):
        n = g.n_intervals * g.substeps
        block = F[:, col:col + n]
        col += n
        others = [j for j in range(3) if j != (leg - 1) % 3]
        if np.min(block[others, :]) < -tol:
            return True
    return False


def _analyse(params, design, mdl, p, grids, z, nodes, legs, e) -> PeriodicOrbit:
    k = len(grids) // 2
    ends = np.cumsum([g.n_intervals for g in grids]) - 1
    s0 = np.r_[0.0, 0.0, 0.0, z[:3]]
    starts = [s0] + [nodes[:, ends[2 * j - 1]] for j in range(1, k)]
    X = np.array([state_to_section(s) for s in starts])
    DP = np.asarray(map_numeric(mdl, tuple(grids))(X[0], z[3:], p, e)[1])
    end = nodes[:, ends[-1]]
    T = z[3:]
    orbit = PeriodicOrbit(design, False, "", k, X, T, list(legs),
                          float(end[2] - s0[2]), float(math.hypot(end[0], end[1]) / T.sum()),
                          spectrum(DP))
    orbit.verification = verify_orbit(params, design, X[0], T, legs, DP)
    v = orbit.verification
    orbit.success = bool(v["passed"])
    orbit.message = "period-%d orbit found and verified" % k if orbit.success else \
        (f"verification failed: return error {v['return_error']:.1e}, durations differ by "
         f"{v['duration_error']:.1e} s, legs {'match' if v['legs_match'] else 'differ'}")
    return orbit


def _simulated_map(sim, x, k):
    st = sim.run(section_to_state(x), strides=k)
    return state_to_section(st[-1].s1), st


def verify_orbit(params: Params, design: Design, x0, durations, legs, DP, tol: float = 1e-6,
                 h: float = 1e-6) -> dict:
    """Simulate the k strides from ``x0`` (section coordinates) and compare.

    Returns ``passed``, ``return_error`` (max |P^k(x0) - x0| over v, delta, omega),
    ``duration_error`` [s], ``legs_match``, ``liftoff_legs`` (simulated) and
    ``jacobian_fd_error`` (max |DP - central differences of the simulated map|, step h).
    """
    sim = Simulator(params, design)
    sim = compiled_simulator(sim) or sim
    k = len(durations) // 2
    x1, st = _simulated_map(sim, np.asarray(x0, float), k)
    idx = [0, 1, 3]
    ret = float(np.max(np.abs(x1[idx] - np.asarray(x0)[idx])))
    sim_legs = [s.liftoff_leg for s in st]
    dur = float(np.max(np.abs(np.array([s.duration for s in st]) - np.asarray(durations))))
    fd = np.zeros((4, 4))
    for i in range(4):
        dx = np.zeros(4)
        dx[i] = h
        fd[:, i] = (_simulated_map(sim, x0 + dx, k)[0] - _simulated_map(sim, x0 - dx, k)[0]) / (2 * h)
    jac = float(np.max(np.abs(fd - DP)))
    match = sim_legs == list(legs)
    return {"passed": bool(match and ret < tol and dur < tol and jac < 1e3 * tol),
            "return_error": ret, "duration_error": dur, "legs_match": match,
            "liftoff_legs": sim_legs, "jacobian_fd_error": jac}
