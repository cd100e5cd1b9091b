"""Find, analyse and verify one periodic gait: the library's main entry point.

>>> from hexopt import Params, Design, solve_gait
>>> gait = solve_gait(Params(), Design(V_des=0.25, f_hz=10.0))
>>> gait.stable, gait.mean_speed                                      # doctest: +SKIP
(True, 0.26...)
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from hexopt.analysis.numerical_warnings import gait_warnings
from hexopt.analysis.plausibility import check_point
from hexopt.interrupt import check as check_interrupt
from hexopt.maps.stability import Spectrum, spectrum, stride_map_numeric
from hexopt.sim.verify import compiled_simulator, verify_gait
from hexopt.model.dynamics import Model
from hexopt.model.dynamics import model as standard_model
from hexopt.params import Design, Params
from hexopt.results.records import GaitRecord, GaitStatus
from hexopt.sim.simulator import Simulator, design_touchdown_state, section_to_state, state_to_section
from hexopt.transcription.periodic import GaitNLP, NLPResult
from hexopt.transcription.shooting import StanceGrid, propagate_function

#: Hind leg of each tripod (index within the tripod): the usual first to lift off.
HIND = 2


@dataclass(frozen=True)
class SolverOptions:
    """Numerical settings of a gait solve.

    Attributes
    ----------
    intervals : int
        Shooting intervals per stance before pi/Omega (>= 4).
    substeps : int
        RK4 steps per interval (F_i >= 0 is enforced after each).
    formulation : {"symmetric", "full"}
        Half-stride with reflection (straight gaits) or full stride (any gait).
    tol : float
        Ipopt tolerance.
    max_iter : int
        Ipopt iteration budget per NLP solve; a point that exhausts it fails with status
        ``iteration_limit``.
    max_wall_time : float or None
        Wall-time budget [s] of one point: each Ipopt call stops at it
        (``Maximum_WallTime_Exceeded``), and no further lifting leg is tried once the
        point's solves have used it; such a point fails with status ``time_limit``.  None:
        no limit.
    verify : bool
        Run the independent simulation check.
    fd_jacobian : bool
        Include the finite-difference Jacobian in the verification.
    max_attempts : int
        Re-solves allowed when the simulation finds another liftoff leg or a kink.
    method : {"auto", "ipopt"}
        ``"auto"``: Newton on the square shooting equations first, accepted only if every
        force and bound of the NLP holds, else Ipopt (see :mod:`hexopt.transcription.periodic`);
        ``"ipopt"``: always Ipopt on the full NLP.
    """

    intervals: int = 40
    substeps: int = 1
    formulation: str = "symmetric"
    tol: float = 1e-12
    max_iter: int = 200
    max_wall_time: float | None = None
    verify: bool = True
    fd_jacobian: bool = True
    max_attempts: int = 4
    method: str = "auto"

    def __post_init__(self):
        if self.method not in ("auto", "ipopt"):
            raise ValueError(f"method = {self.method!r}: 'auto' or 'ipopt'")
        if int(self.intervals) != self.intervals or self.intervals < 4:
            raise ValueError(f"intervals = {self.intervals!r}: need a whole number >= 4")
        if self.formulation not in ("symmetric", "full"):
            raise ValueError(f"formulation = {self.formulation!r}: 'symmetric' or 'full'")
        if self.max_wall_time is not None and not self.max_wall_time > 0:
            raise ValueError(f"max_wall_time = {self.max_wall_time!r}: need a number > 0 [s] "
                             f"or None")


@dataclass(frozen=True, eq=False)
class Gait:
    """A periodic gait and its analysis.  ``success`` False means no gait was found.

    Frozen: a changed gait is a new object (:func:`dataclasses.replace`).  Its JSON form
    is :meth:`record` (a :class:`~hexopt.results.records.GaitRecord`).

    Attributes
    ----------
    params, design : Params, Design
    symmetric : bool
        Found with the symmetric half-stride formulation (a straight gait).
    success : bool
    message : str
        What happened, for people.
    status : GaitStatus
        The outcome code reads (default: FOUND if ``success`` else NO_CONVERGENCE).
    fixed_point : ndarray, shape (4,)
        (v [m/s], delta [rad], theta [rad], omega [rad/s]) at left touchdown.
    stance_durations : ndarray, shape (2,)
        Left and right stance durations [s].
    liftoff_legs : list of 2 int
        Leg (1-6) whose force reaches zero first in each stance.
    mean_speed : float
        Stride length / stride period [m/s].
    delta_theta : float
        Heading change per stride [rad].
    spectrum : Spectrum or None
    residual : float
        max |P(x) - x| over (v, delta, omega) from the exact stride map.
    verification : dict or None
    solver : dict
        ``status``, ``iterations``, ``time_s`` (NLP wall time), ``total_time_s``,
        ``attempts`` (what was tried).
    warnings : tuple of dict
        Why the numbers may be numerically meaningless, each ``{kind, message}``
        (:mod:`hexopt.analysis.numerical_warnings`); empty for most gaits.
    """

    params: Params
    design: Design
    symmetric: bool
    success: bool
    message: str
    fixed_point: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    stance_durations: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    liftoff_legs: list = field(default_factory=list)
    mean_speed: float = float("nan")
    delta_theta: float = float("nan")
    spectrum: Spectrum | None = None
    residual: float = float("nan")
    verification: dict | None = None
    solver: dict = field(default_factory=dict)
    grids: tuple = ()
    nlp_result: NLPResult | None = None
    s_end: np.ndarray | None = None
    status: GaitStatus | None = None
    warnings: tuple = ()

    def __post_init__(self):
        if self.status is None:
            object.__setattr__(self, "status",
                               GaitStatus.FOUND if self.success else GaitStatus.NO_CONVERGENCE)

    @property
    def V_des(self) -> float:
        """Desired speed [m/s] of the design."""
        return self.design.V_des

    @property
    def f_hz(self) -> float:
        """Stride frequency [Hz] of the design."""
        return self.design.f_hz

    @property
    def stride_period(self) -> float:
        return float(np.sum(self.stance_durations))

    @property
    def stable(self) -> bool:
        return bool(self.spectrum is not None and self.spectrum.stable)

    @property
    def spectral_radius(self) -> float:
        return self.spectrum.spectral_radius if self.spectrum is not None else float("nan")

    @property
    def turning_radius(self) -> float:
        """Radius [m] of the circle the COM follows (inf for a straight gait)."""
        if not self.success or abs(self.delta_theta) < 1e-9:
            return float("inf")
        chord = self.mean_speed * self.stride_period
        return chord / (2 * abs(math.sin(self.delta_theta / 2)))

    def touchdown_state(self) -> np.ndarray:
        return section_to_state(self.fixed_point)

    def record(self) -> GaitRecord:
        """The gait entry of ``solution.json`` as a record (SI units)."""
        fp = self.fixed_point
        eig = self.spectrum.eigenvalues if self.spectrum is not None else np.full(4, np.nan)
        return GaitRecord(
            V_des=self.design.V_des, f_hz=self.design.f_hz, symmetric=self.symmetric,
            success=self.success, status=self.status, message=self.message,
            fixed_point=tuple(map(float, fp)),
            mean_speed=self.mean_speed, stride_period=self.stride_period,
            stance_durations=tuple(float(t) for t in self.stance_durations),
            liftoff_legs=tuple(self.liftoff_legs),
            delta_theta_per_stride=self.delta_theta, turning_radius_m=self.turning_radius,
            eigenvalues=tuple((float(z.real), float(z.imag)) for z in eig),
            trivial_eigenvalue_index=None if self.spectrum is None else self.spectrum.trivial,
            invariance_error=None if self.spectrum is None else self.spectrum.invariance_error,
            spectral_radius=self.spectral_radius, stability_margin=1.0 - self.spectral_radius,
            stable=self.stable, residual=self.residual, verification=self.verification,
            solver=self.solver,
            feet_body_m=tuple(tuple(b) for b in self.design.feet_of(self.params)),
            warnings=tuple(self.warnings))

    def to_dict(self) -> dict:
        """The gait entry of ``solution.json`` (:class:`~hexopt.results.records.GaitRecord`)."""
        return self.record().to_dict()

    @classmethod
    def from_record(cls, record: GaitRecord, params: Params, design: Design) -> "Gait":
        """A gait from its record, without solving: the fields a record holds (no spectrum,
        grids or NLP result), enough for its schedules or as a continuation guess."""
        return cls(params, design, record.symmetric, record.success, record.message,
                   fixed_point=np.asarray(record.fixed_point, float),
                   stance_durations=np.asarray(record.stance_durations, float),
                   liftoff_legs=list(record.liftoff_legs), mean_speed=record.mean_speed,
                   delta_theta=record.delta_theta_per_stride, residual=record.residual,
                   verification=record.verification, solver=record.solver, status=record.status,
                   warnings=tuple(record.warnings))


# --- NLP cache ---------------------------------------------------------------------------

@functools.lru_cache(maxsize=64)
def gait_nlp(mdl: Model, formulation: str, grids: tuple, tol: float, max_iter: int,
             method: str = "auto", max_wall_time: float | None = None) -> GaitNLP:
    """One NLP per model structure, formulation, grid, method and budget, reused across
    speeds."""
    ipopt = {"tol": tol, "max_iter": max_iter}
    if max_wall_time is not None:
        ipopt["max_wall_time"] = float(max_wall_time)
    return GaitNLP(mdl, formulation, grids, ipopt=ipopt, newton=method == "auto")


#: Ipopt's return statuses of an exhausted budget, and the gait status each gives.
BUDGET_STATUS = {"Maximum_Iterations_Exceeded": GaitStatus.ITERATION_LIMIT,
                 "Maximum_WallTime_Exceeded": GaitStatus.TIME_LIMIT,
                 "Maximum_CpuTime_Exceeded": GaitStatus.TIME_LIMIT}


def _failure(opts: SolverOptions, attempts: list, elapsed: float) -> tuple[GaitStatus, str]:
    """Status and message of a point no attempt solved: a named budget where one ran out
    (time first: it ends the attempts), else no convergence."""
    statuses = [a["status"] for a in attempts]
    timed_out = any(BUDGET_STATUS.get(s) is GaitStatus.TIME_LIMIT for s in statuses) or (
        opts.max_wall_time is not None and elapsed >= opts.max_wall_time)
    if timed_out:
        return GaitStatus.TIME_LIMIT, (f"time budget exceeded: {elapsed:.3g} s of "
                                       f"solver.max_wall_time = {opts.max_wall_time:g} s")
    if statuses and BUDGET_STATUS.get(statuses[-1]) is GaitStatus.ITERATION_LIMIT:
        return GaitStatus.ITERATION_LIMIT, (f"iteration budget exceeded: solver.max_iter = "
                                            f"{opts.max_iter} Ipopt iterations "
                                            f"({len(attempts)} lifting-leg attempt(s))")
    return GaitStatus.NO_CONVERGENCE, f"NLP failed: {statuses[-1] if statuses else 'not run'}"


def _grids(opts: SolverOptions, kinks):
    return tuple(StanceGrid(opts.intervals, bool(k), opts.substeps) for k in kinks)


def _guess(nlp: GaitNLP, mdl, s0, durations, p):
    """Decision vector from touchdown state ``s0`` and stance durations by propagation."""
    stances, s, sigma = [], np.asarray(s0, float), 1.0
    for grid, T in zip(nlp.grids, durations):
        nodes = np.asarray(propagate_function(mdl, grid)(s, T, sigma, p))
        stances.append((nodes, T))
        s, sigma = nodes[:, -1], -sigma
    return nlp.pack(s0, stances)


def solve_gait(params: Params, design: Design, options: SolverOptions | None = None,
               guess: Gait | None = None, formulation: str | None = None,
               initial_state=None, initial_durations=None, initial_legs=None,
               model: Model | None = None) -> Gait:
    """Find the periodic gait at ``design``, its Poincare eigenvalues, and verify it.

    Parameters
    ----------
    params : Params
    design : Design
    options : SolverOptions, optional
    guess : Gait or GaitRecord, optional
        A neighbouring solution to warm-start from (continuation); a record (read back
        from disk) gives its state, durations and legs, a Gait also its NLP solution.
    formulation : {"symmetric", "full"}, optional
        Overrides ``options.formulation``.
    initial_state : array_like, shape (6,), optional
        Touchdown state to start from when there is no ``guess`` (default: the design
        touchdown state of eq. (9)).
    initial_durations : sequence of float, optional
        Stance durations [s] to start from with ``initial_state`` (default 0.95 pi/Omega).
    initial_legs : sequence of int, optional
        Lifting legs (1-6, one per stance of the formulation) to try first with
        ``initial_state`` (default the hind legs), e.g. from a simulated stride.
    model : Model, optional
        The model to solve (default ``model(params)``, the paper's).  A model with its own
        physics or parameters (:class:`~hexopt.model.dynamics.Model` with a ``layout``
        and ``leg_force``) is solved, analysed and verified the same way; the values of
        its added parameters come from ``params.values`` (or their defaults).

    Returns
    -------
    Gait
        ``success`` is False (with ``message``) when no verified gait was found; the
        object is then still returned, never raised.
    """
    opts = options or SolverOptions()
    form = formulation or opts.formulation
    check_interrupt()  # a Ctrl-C swallowed by the last solve stops the run here
    t_start = time.perf_counter()
    check = check_point(params, design)
    if not check.ok:  # fail in microseconds, not after minutes of Ipopt
        return Gait(params, design, form == "symmetric", False, check.message,
                    solver={"status": "not solved", "plausibility": check.figures,
                            "total_time_s": time.perf_counter() - t_start},
                    status=GaitStatus.IMPLAUSIBLE)
    mdl = model if model is not None else standard_model(params)
    p = mdl.layout.pack(params, design)
    half = math.pi / design.omega
    n_st = 1 if form == "symmetric" else 2
    if guess is not None and guess.success:
        s0 = section_to_state(np.asarray(guess.fixed_point, float))  # Gait or GaitRecord
        durations = list(guess.stance_durations[:n_st])
        grids = getattr(guess, "grids", ())
        kinks = [g.kink for g in grids[:n_st]] if grids else [d > half for d in durations]
        lift = [(leg - 1) % 3 for leg in guess.liftoff_legs[:n_st]]
    else:
        s0 = np.asarray(initial_state, float) if initial_state is not None \
            else design_touchdown_state(params, design, mdl)
        durations = list(initial_durations or [0.95 * half] * n_st)[:n_st]
        kinks = [d > half for d in durations]
        lift = [(leg - 1) % 3 for leg in initial_legs][:n_st] if initial_legs else [HIND] * n_st
    sim = Simulator(params, design, model=mdl)
    sim = compiled_simulator(sim) or sim  # the same DOP853 + events in C, if a compiler exists
    attempts, res, tried, sim_stances = [], None, set(), None
    for _ in range(opts.max_attempts):
        key = (tuple(kinks), tuple(lift))
        tried.add(key)
        if opts.max_wall_time is not None and attempts and \
                time.perf_counter() - t_start >= opts.max_wall_time:
            break  # the point's time budget is spent: no further lifting leg
        nlp = gait_nlp(mdl, form, _grids(opts, kinks), opts.tol, opts.max_iter, opts.method,
                       opts.max_wall_time)
        w0 = _guess(nlp, mdl, s0, [min(max(T, 0.2 * half), 2 * half) for T in durations], p)
        warm = guess is not None and getattr(guess, "nlp_result", None) is not None \
            and guess.grids == nlp.grids \
            and guess.symmetric == (form == "symmetric") and not attempts
        res = nlp.solve(p, lift, guess.nlp_result.w if warm else w0,
                        guess.nlp_result.lam_g if warm else None,
                        guess.nlp_result.lam_x if warm else None)
        attempts.append({"lift_legs": _legs(lift), "kinks": list(map(bool, kinks)),
                         "status": res.status, "iterations": res.iterations})
        if not res.success:
            # try another lifting leg from the same guess
            alt = _next_lift(lift, tried, kinks)
            if alt is None:
                break
            lift = alt
            continue
        s0_sol, stances, _ = nlp.unpack(res.w)
        x = state_to_section(s0_sol)
        try:
            sim_stances = sim.run(section_to_state(x), strides=1)
        except RuntimeError as exc:  # no liftoff: keep the NLP answer, report below
            check_interrupt()  # unless it was Ctrl-C inside CasADi
            sim_stances = None
            attempts[-1]["simulation"] = str(exc)
        if sim_stances is None:
            break
        stride_lift = [(st.liftoff_leg - 1) % 3 for st in sim_stances]
        sim_lift = stride_lift[:n_st]
        sim_T = [st.duration for st in sim_stances][:n_st]
        sim_kinks = [t > half * (1 + 1e-9) for t in sim_T]
        full_lift = lift * 2 if form == "symmetric" else lift
        if stride_lift == list(full_lift) and list(sim_kinks) == list(kinks):
            break
        # The simulation found an earlier crossing of another leg (or the kink): switch.
        attempts[-1]["simulation_lift_legs"] = [st.liftoff_leg for st in sim_stances]
        new = (tuple(sim_kinks), tuple(sim_lift))
        if new in tried:
            break
        s0, durations, kinks, lift = section_to_state(x), sim_T, sim_kinks, sim_lift
    return _analyse(params, design, opts, form, nlp, res, sim, attempts, p, lift, t_start,
                    sim_stances)


def _legs(lift):
    """Tripod indices -> leg numbers (1-3 left, 4-6 right)."""
    lift = list(lift) * (2 if len(lift) == 1 else 1)
    return [lift[0] + 1, lift[1] + 4]


def _next_lift(lift, tried, kinks):
    for j in (HIND, 0, 1):
        cand = tuple([j] * len(lift))
        if (tuple(kinks), cand) not in tried:
            return list(cand)
    return None


def _analyse(params, design, opts, form, nlp, res, sim, attempts, p, lift, t_start,
             sim_stances=None):
    symmetric = form == "symmetric"
    solver = {"status": res.status if res else "not run", "method": res.method if res else None,
              "iterations": res.iterations if res else 0,
              "time_s": res.time_s if res else 0.0, "attempts": attempts}
    if res is None or not res.success:
        solver["total_time_s"] = time.perf_counter() - t_start
        status, message = _failure(opts, attempts, solver["total_time_s"])
        return Gait(params, design, symmetric, False, message, solver=solver, grids=nlp.grids,
                    nlp_result=res, status=status)
    s0, stances, _ = nlp.unpack(res.w)
    x = state_to_section(s0)
    T = [st[1] for st in stances]
    grids = nlp.grids
    if symmetric:
        T, grids = T * 2, grids * 2
    legs = _legs(lift)
    e = np.eye(3)
    fn = stride_map_numeric(nlp.mdl, grids[0], grids[1])
    x_next, DP, guards, _, _, s_end = (np.asarray(v) for v in
                                       fn(x, T[0], T[1], p, e[legs[0] - 1], e[legs[1] - 4]))
    x_next = x_next.ravel()
    s_end = s_end.ravel()
    d = np.abs(x_next - x)
    d[2] = 0.0
    residual = float(max(d.max(), np.abs(guards).max() / max(np.abs(params.amplitudes).max(), 1e-30)))
    chord = math.hypot(s_end[0], s_end[1])
    success, message, status, verification = True, "gait found", GaitStatus.FOUND, None
    if opts.verify:
        # sim_stances: the stride from this very x, simulated by the loop above
        verification = verify_gait(sim, x, T, legs, DP, fd=opts.fd_jacobian, stances=sim_stances)
        if not verification["passed"]:
            success, status = False, GaitStatus.VERIFICATION_FAILED
            message = "verification failed: " + verification["message"]
    solver["total_time_s"] = time.perf_counter() - t_start
    spec = spectrum(DP)
    warnings = ()
    if success:
        errors = [spec.invariance_error] + ([verification.get("jacobian_fd_error")]
                                            if verification else [])
        errors = [e for e in errors if e is not None]
        warnings = tuple(gait_warnings(
            stride_m=chord, leg_m=max(math.hypot(*b) for b in design.feet_of(params)),
            DP=DP, trivial=spec.eigenvalues[spec.trivial],
            jacobian_error=max(errors) if verification and
            verification.get("jacobian_fd_error") is not None else None))
    return Gait(params, design, symmetric, success, message, fixed_point=x,
                stance_durations=np.asarray(T), liftoff_legs=legs, mean_speed=chord / sum(T),
                delta_theta=float(x_next[2] - x[2]), spectrum=spec, residual=residual,
                verification=verification, solver=solver, grids=grids, nlp_result=res,
                s_end=s_end, status=status, warnings=warnings)
