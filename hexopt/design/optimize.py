"""Optimal designs: periodic-gait NLPs of one or several speeds stacked into one Ipopt problem.

A design optimisation chooses numbers that are fixed entries of the parameter vector ``p``
in a gait solve -- foot placements (``feet``), the stride frequency (``f_hz``), hip shifts
(``d_shift``, ``d_shift_l``) -- together with every gait variable, in one NLP:

    minimise    J(w_1..w_K, theta, y)
    subject to  the shooting, periodicity, guard and F_i >= 0 constraints of each block k
                (:class:`~hexopt.transcription.periodic.GaitNLP`, "symmetric", at speed k),
                the free entries of p_k being functions of the shared design vector theta;
                the lifted sensitivity recursion and the eigenvalue-radius conditions of
                each block (when the margin enters); epigraph bounds; the speed target.

Decision vector of the stacked problem, in order::

    x = [w_1, Y_1, z_1, ..., w_K, Y_K, z_K, theta, rho, peak]

``w_k`` gait variables of block k (GaitNLP layout without q: z0, nodes, T); ``Y_k`` the
node sensitivities and ``z_k`` = (real root, quadratic factor) of its half-stride
characteristic polynomial (:mod:`hexopt.design.objectives`), present when the margin is
an objective or a constraint; ``theta`` the design variables (:class:`Variable`);
``rho`` the bound on the half-stride eigenvalue moduli (margin = 1 - rho^2) and ``peak``
the epigraph variable of the peak moment, each only when used.

The objectives: ``max_margin`` minimises rho (the smallest margin over the speeds is
maximised); ``min_moment`` the stride integral of the summed squared coxa-femur moments
(summed over the speeds); ``min_peak_moment`` the largest |coxa-femur moment| at any node.

Each block is a :class:`~hexopt.transcription.periodic.GaitNLP` built through its public
API: the design vector theta is its shared ``design_symbol``, each :class:`Term` says
through a :class:`~hexopt.transcription.periodic.DesignMap` which entries of the block's
``p`` (by layout name) the variables set at that speed, the sensitivities, margin
conditions, epigraph and speed constraints are named terms of a
:class:`~hexopt.transcription.periodic.GaitStack`, and every measure (DG, moment cost,
<v>, node moments) is an output read by name.

Every optimum is re-checked (:func:`recheck`): the gait is solved again at the optimal
design by :func:`~hexopt.analysis.gait.solve_gait` (with its independent event-detecting
simulation and finite-difference Jacobian), its eigenvalues come from the full-stride map
of :mod:`hexopt.maps.stability`, and its moments from the simulation.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.design import objectives as obj
from hexopt.design.moments import moment_summary
from hexopt.model.dynamics import model
from hexopt.params import Design, Params
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.stack import GaitStack, StackBlock
from hexopt.transcription.terms import Constraint, DesignMap, Objective, entry_names
from hexopt.transcription.terms import Variable as StackVariable

OBJECTIVES = ("min_moment", "min_peak_moment", "max_margin")
#: Lower bound of the half-stride radius bound rho.
RHO_MIN = 0.0
MARGIN_FORMS = ("deflated", "jury")
#: Ipopt's largest Hessian regularisation in the design NLPs (its default is 1e20).
MAX_HESSIAN_PERTURBATION = 1e10
#: Entry names of the foot placements (b1_e1, b1_e2, ..., b3_e2).
FEET = entry_names("feet")

# --- design variables ----------------------------------------------------------------------

@dataclass(frozen=True)
class Variable:
    """One scalar design variable.

    Attributes
    ----------
    name : str
        E.g. ``"b1_e1"`` (leg 1 foot, lateral), ``"f_hz"``.
    unit : str
    lower, upper : float
        Bounds.
    value : float
        Initial value (clipped into the bounds).
    """

    name: str
    unit: str
    lower: float
    upper: float
    value: float


class Term:
    """A group of design variables and how they set entries of each block's ``p``.

    Subclasses define ``variables`` (list of :class:`Variable`) and
    ``entries(theta, k) -> {entry name: expression}`` where ``theta`` holds this term's
    variables (CasADi or numpy), ``k`` is the block (speed) index and the names are those
    of :data:`hexopt.params.LAYOUT` (values in its units: f_hz in Hz).
    """

    variables: list

    def entries(self, theta, k) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError


class FeetTerm(Term):
    """Foot touchdown points b_1..b_3 (e1, e2) [m] shared by every speed (``feet``)."""

    def __init__(self, initial, lower, upper):
        self.variables = [Variable(f"b{i + 1}_e{j + 1}", "m", float(lower[i][j]),
                                   float(upper[i][j]), float(initial[i][j]))
                          for i in range(3) for j in range(2)]

    def entries(self, theta, k):
        return {name: theta[i] for i, name in enumerate(FEET)}


class TouchdownLawTerm(Term):
    """Touchdown law b_i(V) = b_i + s_i max(V - V_break, 0): the slopes s_i are free.

    The Appendix law of protocol IV is one such law (``APPENDIX_SLOPES``).
    """

    def __init__(self, nominal, speeds, initial_slopes, bound, breakpoint=0.25):
        self.nominal = np.asarray(nominal, float).ravel()
        self.excess = [max(float(v) - breakpoint, 0.0) for v in speeds]
        init = np.asarray(initial_slopes, float).ravel()
        self.variables = [Variable(f"slope_b{i // 2 + 1}_e{i % 2 + 1}", "m/(m/s)",
                                   float(-bound), float(bound), float(init[i]))
                          for i in range(6)]

    def entries(self, theta, k):
        return {name: self.nominal[i] + theta[i] * self.excess[k] for i, name in enumerate(FEET)}


class FrequencyTerm(Term):
    """One free stride frequency f_k [Hz] per speed (``f_hz``)."""

    def __init__(self, initial, lower, upper):
        self.variables = [Variable(f"f{k + 1}_hz", "Hz", float(lower), float(upper), float(f))
                          for k, f in enumerate(initial)]

    def entries(self, theta, k):
        return {"f_hz": theta[k]}


class FrequencyLawTerm(Term):
    """A piecewise-linear frequency law through free knot frequencies, shared by all speeds.

    f_k = sum_j w_kj f_j with the linear-interpolation weights w_kj of speed k
    between the fixed knot speeds (constant beyond the end knots).
    """

    def __init__(self, speeds, knots, initial, lower, upper):
        knots = np.asarray(knots, float)
        self.weights = np.array([np.interp(v, knots, np.eye(len(knots))[j])
                                 for v in speeds for j in range(len(knots))]
                                ).reshape(len(speeds), len(knots))
        self.variables = [Variable(f"f_knot{j + 1}_hz", "Hz", float(lower), float(upper),
                                   float(f)) for j, f in enumerate(initial)]
        self.knots = tuple(float(v) for v in knots)

    def entries(self, theta, k):
        return {"f_hz": sum(self.weights[k, j] * theta[j] for j in range(len(self.variables)))}


class ShiftTerm(Term):
    """Constant hip shifts along e2 of legs 1-3 [m] (``d_shift``); ``d_shift_l`` follows
    if wanted."""

    def __init__(self, initial, bounds, l_follows_shift=True):
        self.follows = bool(l_follows_shift)
        self.variables = [Variable(f"d_shift{i + 1}", "m", float(bounds[i][0]),
                                   float(bounds[i][1]), float(initial[i])) for i in range(3)]

    def entries(self, theta, k):
        out = {f"d_shift{i + 1}": theta[i] for i in range(3)}
        if self.follows:
            out.update({f"d_shift_l{i + 1}": theta[i] for i in range(3)})
        return out


# --- specification and result ---------------------------------------------------------------

@dataclass(frozen=True)
class DesignSpec:
    """What to optimise and within which bounds.

    Attributes
    ----------
    objective : {"min_moment", "min_peak_moment", "max_margin"}
        ``min_moment``: stride integral of the summed squared coxa-femur moments (summed
        over the speeds); ``min_peak_moment``: the largest |coxa-femur moment| at any node
        of any speed; ``max_margin``: the smallest stability margin over the speeds,
        maximised (the spectral-radius bound rho is minimised).
    feet_lower_m, feet_upper_m : 3 (e1, e2) pairs or None
        Bounds on the foot placements of legs 1-3 [m] (right tripod mirrored); None keeps
        the feet of the designs.  With several speeds the feet are one set for all.
    frequency_bounds_hz : (lo, hi) or None
        Stride frequency bounds [Hz]; None keeps each design's frequency.
    frequency_knots_mps : tuple of float or None
        With free frequencies and several speeds: knot speeds [m/s] of one piecewise-linear
        law f(V_des) shared by all speeds (its knot frequencies are the design variables);
        None gives each speed its own frequency.
    d_shift_bounds_m : 3 (lo, hi) pairs or None
        Bounds on constant hip shifts of legs 1-3 along e2 [m]; None keeps the designs'.
    l_follows_shift : bool
        Whether l_i is recomputed with the shifted hips (see ``Design``).
    target_speed_mps : float or None
        Equality constraint on the true forward speed <v> [m/s] (one-speed problems).
    min_margin : float or None
        Lower bound on the stability margin 1 - spectral radius [-].
    max_iter : int
        Ipopt iterations.
    tol : float
        Ipopt tolerance.
    hessian : {"exact", "limited-memory"}
    margin_form : {"deflated", "jury"}
        Form of the eigenvalue-radius constraints (see :class:`DesignNLP`).
    liftoff_margin_N : float
        The two legs that do not lift off keep at least this force [N] at liftoff
        (default 1e-4 N, 2 % of the largest Table 1 amplitude).  Without it an optimiser
        can park the gait where two forces vanish together, a corner of the stride map
        whose one-sided Jacobians disagree (the re-check then fails).
    """

    objective: str = "max_margin"
    feet_lower_m: tuple | None = None
    feet_upper_m: tuple | None = None
    frequency_bounds_hz: tuple | None = None
    frequency_knots_mps: tuple | None = None
    d_shift_bounds_m: tuple | None = None
    l_follows_shift: bool = True
    target_speed_mps: float | None = None
    min_margin: float | None = None
    max_iter: int = 500
    tol: float = 1e-9
    hessian: str = "exact"
    margin_form: str = "deflated"
    liftoff_margin_N: float = 1e-4

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective = {self.objective!r}: one of {OBJECTIVES}")
        if (self.feet_lower_m is None) != (self.feet_upper_m is None):
            raise ValueError("feet_lower_m and feet_upper_m must be given together")
        if self.feet_lower_m is not None:
            lo, hi = np.asarray(self.feet_lower_m, float), np.asarray(self.feet_upper_m, float)
            if lo.shape != (3, 2) or hi.shape != (3, 2):
                raise ValueError(f"feet bounds need shape (3, 2), got {lo.shape} and {hi.shape}")
            bad = np.argwhere(lo > hi)
            if bad.size:
                i, j = bad[0]
                raise ValueError(f"feet_lower_m[{i}][{j}] = {lo[i, j]} > feet_upper_m[{i}][{j}] "
                                 f"= {hi[i, j]} (leg {i + 1}, e{j + 1})")
        fb = self.frequency_bounds_hz
        if fb is not None and not (len(fb) == 2 and 0 < fb[0] <= fb[1]):
            raise ValueError(f"frequency_bounds_hz = {fb!r}: need [lo, hi] with 0 < lo <= hi")
        if self.frequency_knots_mps is not None and fb is None:
            raise ValueError("frequency_knots_mps needs frequency_bounds_hz (free frequencies)")
        if self.d_shift_bounds_m is not None:
            b = np.asarray(self.d_shift_bounds_m, float)
            if b.shape != (3, 2) or np.any(b[:, 0] > b[:, 1]):
                raise ValueError(f"d_shift_bounds_m = {self.d_shift_bounds_m!r}: 3 (lo, hi) pairs")
        if self.min_margin is not None and not self.min_margin < 1:
            raise ValueError(f"min_margin = {self.min_margin}: need a margin < 1")
        if not (self.liftoff_margin_N >= 0):
            raise ValueError(f"liftoff_margin_N = {self.liftoff_margin_N!r}: a force >= 0 N")
        if self.margin_form not in MARGIN_FORMS:
            raise ValueError(f"margin_form = {self.margin_form!r}: one of {MARGIN_FORMS}")
        if self.hessian not in ("exact", "limited-memory"):
            raise ValueError(f"hessian = {self.hessian!r}: 'exact' or 'limited-memory'")


def spec_from_problem(problem) -> DesignSpec:
    """The :class:`DesignSpec` of a problem file's ``design:`` section."""
    d = problem.design
    if d.objective == "none":
        raise ValueError(f"problem {problem.name!r} has design.objective: none")
    return DesignSpec(objective=d.objective, feet_lower_m=d.feet_lower_m,
                      feet_upper_m=d.feet_upper_m, frequency_bounds_hz=d.frequency_bounds_hz,
                      target_speed_mps=d.target_speed_mps, min_margin=d.min_margin,
                      l_follows_shift=problem.protocol.l_follows_shift)


@dataclass
class OptimumResult:
    """An optimal design, the NLP's view of it and its independent re-check.

    Attributes
    ----------
    success : bool
        Ipopt converged *and* every re-checked gait was verified.
    status, message : str
    objective : str
    value : float
        The objective in physical units: margin [-] (max_margin), moment cost
        [N^2 m^2 s] (min_moment) or peak moment [N m] (min_peak_moment).
    variables : list of dict
        ``name``, ``unit``, ``value``, ``lower``, ``upper``, ``initial`` of every design
        variable.
    designs : list of Design
        The optimal design at each speed.
    nlp : dict
        Per speed, from the NLP: ``margin``, ``spectral_radius``, ``eigenvalue_moduli``,
        ``moment_cost_N2m2s``, ``peak_joint_N_m``, ``mean_speed``.
    recheck : list of dict
        Per speed, from scratch: gait verification, eigenvalues, margin, moments.
    initial : list of dict
        The same measures for the starting design.
    gaits : list of Gait
        The re-checked gaits.
    solver : dict
        ``status``, ``iterations``, ``time_s`` (Ipopt), ``build_s``, ``total_s``.
    x : ndarray
        The stacked NLP's solution (a warm start for a neighbouring problem).
    design_nlp : DesignNLP
    """

    success: bool
    status: str
    message: str
    objective: str
    value: float = float("nan")
    variables: list = field(default_factory=list)
    designs: list = field(default_factory=list)
    nlp: list = field(default_factory=list)
    recheck: list = field(default_factory=list)
    initial: list = field(default_factory=list)
    gaits: list = field(default_factory=list)
    solver: dict = field(default_factory=dict)
    spec: DesignSpec | None = None
    x: np.ndarray | None = field(default=None, repr=False)
    design_nlp: object = field(default=None, repr=False)

    @property
    def margin(self) -> float:
        """Smallest re-checked stability margin over the speeds."""
        return min((r["margin"] for r in self.recheck), default=float("nan"))

    @property
    def moment_cost(self) -> float:
        """Summed re-checked moment cost over the speeds [N^2 m^2 s]."""
        return float(sum(r["moment_cost_N2m2s"] for r in self.recheck)) if self.recheck \
            else float("nan")

    def feet(self, k=0):
        return self.designs[k].feet if self.designs else None

    def record(self):
        """The ``optimum`` entry as a :class:`~hexopt.results.records.OptimumRecord`."""
        from hexopt.results.records import OptimumRecord
        return OptimumRecord.from_dict(self.to_dict())

    def to_dict(self) -> dict:
        """The ``optimum`` entry of ``solution.json`` (SI units)."""
        unit = {"max_margin": "-", "min_moment": "N^2 m^2 s", "min_peak_moment": "N m"}
        return {
            "success": self.success, "status": self.status, "message": self.message,
            "objective": self.objective, "value": self.value,
            "value_unit": unit.get(self.objective, ""),
            "variables": self.variables,
            "feet_body_m": [list(b) for b in self.designs[0].feet] if self.designs else None,
            "designs": [{"V_des": d.V_des, "f_hz": d.f_hz, "feet_body_m": [list(b) for b in d.feet],
                         "d_shift_m": list(d.d_shift), "l_follows_shift": d.l_follows_shift}
                        for d in self.designs],
            "margin": self.margin, "moment_cost_N2m2s": self.moment_cost,
            "nlp": self.nlp, "recheck": self.recheck, "initial": self.initial,
            "solver": self.solver,
            "spec": None if self.spec is None else {
                k: getattr(self.spec, k) for k in self.spec.__dataclass_fields__},
        }


# --- the stacked NLP ------------------------------------------------------------------------

def gait_block(mdl, grid, lift, design=None, design_symbol=None, free=(),
               margin=False):
    """A symmetric gait NLP with the design measures registered as outputs.

    Outputs: ``moment_cost`` [N^2 m^2 s] (:func:`~hexopt.design.objectives.
    stride_moment_cost`), ``mean_speed`` [m/s], ``Mj`` (vec of the (3, n + 1) node
    coxa-femur moments [N m]) and ``F_end`` (liftoff forces [N]); with ``margin`` also
    ``DG`` (vec of the 3x3 half-stride Jacobian, column major) and ``sensitivity`` (the
    lifted recursion's residual), functions of the lifted sensitivities ``hsj.Y`` too.

    Returns
    -------
    nlp : GaitNLP
        Its nlpsol is never built when the block lives in a :class:`GaitStack`.
    hsj : HalfStrideJacobian or None
    """
    nlp = GaitNLP(mdl, "symmetric", (grid,), free=free, design=design,
                  design_symbol=design_symbol)
    hsj = obj.HalfStrideJacobian(nlp, int(lift)) if margin else None
    out = {"moment_cost": obj.stride_moment_cost(nlp),
           "mean_speed": obj.mean_speed(nlp),
           "Mj": ca.vec(obj.node_joint_moments(nlp)),
           "F_end": nlp.stance(0).F[:, -1]}
    if hsj is not None:
        out.update(DG=ca.vec(hsj.DG), sensitivity=hsj.residual)
    return nlp, hsj, out


class DesignNLP:
    """Several symmetric gait NLPs (one per speed) sharing design variables.

    Decision vector: ``[w_1, Y_1, z_1, ..., w_K, Y_K, z_K, theta, rho, peak]`` with ``w_k``
    the gait variables of block k (GaitNLP layout without q), ``Y_k`` its lifted
    sensitivities (:class:`~hexopt.design.objectives.HalfStrideJacobian`) and ``z_k`` the
    root factorisation, only when the margin enters, ``theta`` the design variables and
    ``rho``, ``peak`` the auxiliary bounds, each only when used.  It is a
    :class:`~hexopt.transcription.periodic.GaitStack` (``stack``) of GaitNLP blocks whose
    shared design symbol is theta.

    Parameters
    ----------
    params : Params
    designs : list of Design
        One per speed; supply the fixed entries of each block's ``p``.
    terms : list of Term
        Design variables and how they enter ``p``.
    grids : list of StanceGrid
        Shooting grid of each block (from its initial gait).
    lifts : list of int
        Lifting leg (0-2 within the tripod) of each block.
    objective : str
        One of :data:`OBJECTIVES`.
    scales : dict
        ``cost`` [N^2 m^2 s] and ``peak`` [N m]: objective normalisation (the initial
        values), so that Ipopt sees numbers near 1.
    target_speed : float or None
        <v> [m/s] of every block.
    min_margin : float or None
    ipopt : dict
        Extra Ipopt options.
    hessian : {"exact", "limited-memory"}
    liftoff_margin : float
        Lower bound [N] on the forces of the two non-lifting legs at liftoff.
    margin_form : {"deflated", "jury"}
        How "all nontrivial half-stride eigenvalues in |lambda| <= rho" is written:
        :func:`~hexopt.design.objectives.margin_constraints` (the deflated root
        conditions by default, or the Jury conditions).
    """

    def __init__(self, params, designs, terms, grids, lifts, objective, scales,
                 target_speed=None, min_margin=None, ipopt=None, hessian="exact",
                 margin_form="deflated", liftoff_margin=0.0):
        if margin_form not in MARGIN_FORMS:
            raise ValueError(f"margin_form = {margin_form!r}: one of {MARGIN_FORMS}")
        t0 = time.perf_counter()
        self.params, self.designs, self.terms = params, list(designs), list(terms)
        self.objective, self.scales, self.min_margin = objective, scales, min_margin
        mdl = model(params)
        self.variables = [v for t in self.terms for v in t.variables]
        names = tuple(v.name for v in self.variables)
        theta = ca.MX.sym("theta", len(self.variables))
        self.use_rho = objective == "max_margin" or min_margin is not None
        use_peak = objective == "min_peak_moment"
        rho, peak = ca.MX.sym("rho"), ca.MX.sym("peak")
        blocks, costs, self.hsj, self.nlps = [], [], [], []
        for k, (design, grid, lift) in enumerate(zip(self.designs, grids, lifts)):
            dmap = DesignMap(names, functools.partial(self._entries, k=k))
            nlp, hsj, out = gait_block(mdl, grid, lift, design=dmap,
                                       design_symbol=theta, margin=self.use_rho)
            variables, cons = [], []
            if self.use_rho:
                nz = 3 if margin_form == "deflated" else 0
                zk = ca.MX.sym(f"z{k}", nz)            # real root and quadratic factor
                variables += [StackVariable("Y", hsj.Y), StackVariable("z", zk)]
                cons.append(Constraint("sensitivity", out["sensitivity"], 0.0, 0.0))
                cons += obj.margin_constraints(rho, hsj.DG, margin_form, zk)
            if use_peak:
                Ms = out["Mj"] / scales["peak"]
                cons += [Constraint("peak_upper", peak - Ms, 0.0, np.inf),
                         Constraint("peak_lower", peak + Ms, 0.0, np.inf)]
            if liftoff_margin > 0:
                # Keep the other two legs loaded at liftoff: a second force reaching zero
                # there is a corner of the stride map, where no margin means anything.
                others = [j for j in range(3) if j != int(lift)]
                cons.append(Constraint("liftoff_margin", out["F_end"][others],
                                       liftoff_margin, np.inf))
            if target_speed is not None:
                cons.append(Constraint("target_speed", out["mean_speed"], target_speed,
                                       target_speed))
            costs.append(out["moment_cost"])
            blocks.append(StackBlock(nlp, mdl.layout.pack(params, design), (int(lift),),
                                     design.omega, tuple(variables), tuple(cons),
                                     {n: e for n, e in out.items() if n != "sensitivity"}))
            self.hsj.append(hsj)
            self.nlps.append(nlp)
        self.lifts = [int(l) for l in lifts]
        self.p_base = [blk.p for blk in blocks]
        stack_vars = [StackVariable("theta", theta, [v.lower for v in self.variables],
                                    [v.upper for v in self.variables])]
        if self.use_rho:
            stack_vars.append(StackVariable(
                "rho", rho, RHO_MIN,
                math.sqrt(1.0 - min_margin) if min_margin is not None else np.inf))
        if use_peak:
            stack_vars.append(StackVariable("peak", peak, 0.0, np.inf))
        f = {"max_margin": rho, "min_moment": sum(costs) / scales["cost"],
             "min_peak_moment": peak}[objective]
        # max_hessian_perturbation: Ipopt's default (1e20) let the Sect. 4.3 touchdown-law
        # NLP, on one two-core AMD EPYC machine, walk into regularisations of 1e15 with a
        # dual infeasibility of 1e17, and at ~20 s an iteration (MUMPS reallocating) never
        # end; capped at 1e10 it takes another path and converges (306 iterations, 138 s,
        # with OpenBLAS's thread per core; 337 iterations with one BLAS thread).  One BLAS
        # thread without the cap does not blow up but stops at max_iter (500 iterations,
        # 235 s, worst margin 0.6145): the cap stays.
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-9, "ipopt.max_iter": 500, "ipopt.mu_strategy": "adaptive",
                "ipopt.max_hessian_perturbation": MAX_HESSIAN_PERTURBATION}
        if hessian != "exact":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        opts.update({f"ipopt.{k}": v for k, v in (ipopt or {}).items()})
        self.stack = GaitStack(blocks, stack_vars, [Objective(objective, f)], options=opts)
        st = self.stack
        self.x, self.g = st.x, st.g
        self.w_index = [st.block_index[k]["w"] for k in range(len(blocks))]
        self.Y_index = [st.block_index[k]["Y"] for k in range(len(blocks))] if self.use_rho else []
        self.z_index = [st.block_index[k]["z"] for k in range(len(blocks))] if self.use_rho else []
        self.theta_index = st.index["theta"]
        self.rho_index = st.index["rho"].start if self.use_rho else None
        self.peak_index = st.index["peak"].start if use_peak else None
        self.build_s = time.perf_counter() - t0

    def _entries(self, v, k):
        """Entries of block k's ``p`` (by name) from the design variables ``v`` (by name)."""
        ent = {}
        for t in self.terms:
            ent.update(t.entries([v[x.name] for x in t.variables], k))
        return ent

    def p_of(self, theta, k):
        """Full numeric parameter vector of block k at design values ``theta``."""
        return self.nlps[k].p_value(self.p_base[k], np.asarray(theta, float))

    def design_of(self, theta, k) -> Design:
        """The :class:`Design` of block k at design values ``theta``."""
        pv = self.nlps[k].mdl.layout.view(self.p_of(theta, k))
        d = self.designs[k]
        shift = [float(v) for v in pv.d_shift]
        shift_l = [float(v) for v in pv.d_shift_l]
        follows = bool(np.allclose(shift_l, shift)) if np.any(shift) else d.l_follows_shift
        return Design(V_des=d.V_des, f_hz=float(pv.f_hz),
                      feet=tuple((float(e1), float(e2)) for e1, e2 in pv.feet),
                      d_shift=tuple(shift), l_follows_shift=follows)

    def initial_guess(self, ws, peak0=1.0, theta=None, rho_factor=1.02):
        """Decision vector from each block's gait variables ``ws`` (GaitNLP layout, no q).

        The lifted sensitivities follow by forward recursion, the root factorisation and
        rho (``rho_factor`` times the largest half-stride eigenvalue modulus) from DG there.
        """
        if theta is None:
            theta = np.array([np.clip(v.value, v.lower, v.upper) for v in self.variables])
        x = np.zeros(self.x.shape[0])
        for k, nlp in enumerate(self.nlps):
            w = np.asarray(ws[k], float)[:nlp.w_own.shape[0]]
            x[self.w_index[k]] = w
            if self.use_rho:
                x[self.Y_index[k]] = self.hsj[k].initial_Y(
                    nlp, nlp.p_par, np.r_[w, theta], self.p_base[k]).ravel(order="F")
        x[self.theta_index] = theta
        if self.use_rho:
            out = self.stack.evaluate(x)
            radius = 0.0
            for k in range(len(self.nlps)):
                DG = np.asarray(out[f"DG[{k}]"]).reshape(3, 3, order="F")
                if self.z_index[k].stop > self.z_index[k].start:
                    x[self.z_index[k]] = obj.deflation_start(DG)
                radius = max(radius, np.abs(np.linalg.eigvals(DG)).max())
            x[self.rho_index] = rho_factor * radius
        if self.peak_index is not None:
            x[self.peak_index] = peak0
        return x

    def bounds(self):
        """``(lbx, ubx)`` of the stacked decision vector."""
        return self.stack.bounds()[:2]

    def solve(self, x0):
        """Run Ipopt from ``x0``: ``(x, f, success, status, iterations, time_s)``."""
        res = self.stack.solve(x0)
        return res.w, res.f, res.success, res.status, res.iterations, res.time_s

    def measures(self, x):
        """Per-block measures from the NLP at decision vector ``x``."""
        out = self.stack.evaluate(x)
        rows = []
        for k in range(len(self.nlps)):
            m = {"V_des": self.designs[k].V_des, "moment_cost_N2m2s": out[f"moment_cost[{k}]"],
                 "mean_speed": out[f"mean_speed[{k}]"],
                 "peak_joint_N_m": float(np.max(np.abs(out[f"Mj[{k}]"])))}
            if self.use_rho:
                lam = np.linalg.eigvals(np.asarray(out[f"DG[{k}]"]).reshape(3, 3, order="F"))
                mods = np.sort(np.abs(lam) ** 2)[::-1]
                m.update(spectral_radius=float(mods[0]), margin=float(1 - mods[0]),
                         eigenvalue_moduli=[float(v) for v in mods],
                         half_stride_eigenvalues=[[float(z.real), float(z.imag)] for z in lam])
            rows.append(m)
        return rows


# --- entry point ----------------------------------------------------------------------------

def build_terms(params, designs, spec: DesignSpec) -> list:
    """Design-variable terms for ``spec`` (feet, frequencies, hip shifts)."""
    terms = []
    if spec.feet_lower_m is not None:
        terms.append(FeetTerm(designs[0].feet_of(params), spec.feet_lower_m, spec.feet_upper_m))
    if spec.frequency_bounds_hz is not None:
        lo, hi = spec.frequency_bounds_hz
        if spec.frequency_knots_mps is not None:
            knots = np.asarray(spec.frequency_knots_mps, float)
            f_init = np.interp(knots, [d.V_des for d in designs], [d.f_hz for d in designs])
            terms.append(FrequencyLawTerm([d.V_des for d in designs], knots, f_init, lo, hi))
        else:
            terms.append(FrequencyTerm([d.f_hz for d in designs], lo, hi))
    if spec.d_shift_bounds_m is not None:
        terms.append(ShiftTerm(designs[0].d_shift, spec.d_shift_bounds_m, spec.l_follows_shift))
    return terms


def _initial_gaits(params, designs, options):
    quick = replace(options, verify=False)
    return [solve_gait(params, d, quick, formulation="symmetric") for d in designs]


def gait_measures(gait) -> dict:
    """Margin, eigenvalues, moments and speed of a gait (the re-check's numbers)."""
    if not gait.success:
        return {"V_des": gait.design.V_des, "success": False, "message": gait.message,
                "margin": float("nan"), "moment_cost_N2m2s": float("nan")}
    mom = moment_summary(gait)
    ver = gait.verification or {}
    return {"V_des": gait.design.V_des, "f_hz": gait.design.f_hz, "success": gait.success,
            "message": gait.message, "verified": bool(ver.get("passed", False)),
            "verification": ver, "margin": float(1 - gait.spectral_radius),
            "spectral_radius": gait.spectral_radius, "stable": gait.stable,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in gait.spectrum.eigenvalues],
            "eigenvalue_moduli": sorted((float(abs(z)) for z in gait.spectrum.nontrivial),
                                        reverse=True),
            "moment_cost_N2m2s": mom["cost_N2m2s"], "rms_joint_N_m": mom["rms_joint_N_m"],
            "peak_joint_N_m": mom["peak_joint_N_m"],
            "peak_joint_per_leg_N_m": mom["peak_joint_per_leg_N_m"],
            "mean_speed": gait.mean_speed, "stance_durations_s": list(map(float, gait.stance_durations)),
            "liftoff_legs": list(gait.liftoff_legs)}


def recheck(params, design: Design, options: SolverOptions, near: Gait | None = None) -> Gait:
    """Solve and verify the gait at ``design`` from scratch (warm-started near ``near``)."""
    opts = replace(options, verify=True, fd_jacobian=True)
    gait = solve_gait(params, design, opts, guess=near, formulation="symmetric")
    if not gait.success and near is not None:
        gait = solve_gait(params, design, opts, formulation="symmetric")
    return gait


def _guess_gait(params, design, nlp, w, lift):
    """A light Gait built from a block's optimal variables, to warm-start the re-check."""
    from hexopt.sim.simulator import state_to_section
    s0, stances, _ = nlp.unpack(np.concatenate([w, np.zeros(nlp.q.numel())]))
    T = stances[0][1]
    return Gait(params, design, True, True, "optimum", fixed_point=state_to_section(s0),
                stance_durations=np.array([T, T]), liftoff_legs=[lift + 1, lift + 4],
                grids=nlp.grids * 2)


def optimize_design(params: Params, designs, spec: DesignSpec, options: SolverOptions | None = None,
                    terms=None, x0=None) -> OptimumResult:
    """Optimise a design over one or several speeds and re-check the optimum.

    Parameters
    ----------
    params : Params
    designs : Design or list of Design
        Starting designs, one per speed (the fixed inputs and the initial guess).
    spec : DesignSpec
    options : SolverOptions, optional
        Gait-solver settings (grid, tolerances) for the blocks and the re-check.
    terms : list of Term, optional
        Custom design variables (e.g. :class:`TouchdownLawTerm`); default from ``spec``.
    x0 : ndarray, optional
        Warm start of the stacked NLP (``OptimumResult.x`` of a neighbouring problem with
        the same variables, e.g. on a Pareto front).

    Returns
    -------
    OptimumResult
        Never raises for a failed solve: ``success`` False and ``message`` say why.
    """
    t_start = time.perf_counter()
    opts = options or SolverOptions()
    designs = [designs] if isinstance(designs, Design) else list(designs)
    if not designs:
        raise ValueError("designs: need at least one Design")
    if spec.target_speed_mps is not None and len(designs) > 1:
        raise ValueError("target_speed_mps applies to one-speed problems only")
    terms = build_terms(params, designs, spec) if terms is None else terms
    if not terms:
        raise ValueError("nothing to optimise: give feet bounds, frequency bounds or shift bounds")
    gaits0 = _initial_gaits(params, designs, opts)
    bad = [g for g in gaits0 if not g.success]
    if bad:
        return OptimumResult(False, "initial gait failed",
                             f"no gait at the starting design V_des = {bad[0].design.V_des}: "
                             f"{bad[0].message}", spec.objective, spec=spec)
    init = [gait_measures(replace(g, verification=None)) for g in gaits0]
    scales = {"cost": sum(m["moment_cost_N2m2s"] for m in init),
              "peak": max(m["peak_joint_N_m"] for m in init)}
    lifts = [(g.liftoff_legs[0] - 1) % 3 for g in gaits0]
    grids = [g.grids[0] for g in gaits0]
    t_build = time.perf_counter()
    dn = DesignNLP(params, designs, terms, grids, lifts, spec.objective, scales,
                   spec.target_speed_mps, spec.min_margin,
                   ipopt={"tol": spec.tol, "max_iter": spec.max_iter}, hessian=spec.hessian,
                   margin_form=spec.margin_form, liftoff_margin=spec.liftoff_margin_N)
    build_s = time.perf_counter() - t_build
    guess = dn.initial_guess([g.nlp_result.w for g in gaits0], 1.02) if x0 is None \
        else np.asarray(x0, float)
    x, f, ok, status, iters, t_nlp = dn.solve(guess)
    theta = x[dn.theta_index]
    nlp_meas = dn.measures(x)
    opt_designs = [dn.design_of(theta, k) for k in range(len(designs))]
    gaits = []
    for k, d in enumerate(opt_designs):
        near = _guess_gait(params, d, dn.nlps[k], x[dn.w_index[k]], dn.lifts[k])
        gaits.append(recheck(params, d, opts, near))
    checks = [gait_measures(g) for g in gaits]
    if spec.objective == "max_margin":
        value = min(m["margin"] for m in nlp_meas)
    elif spec.objective == "min_moment":
        value = sum(m["moment_cost_N2m2s"] for m in nlp_meas)
    else:
        value = max(m["peak_joint_N_m"] for m in nlp_meas)
    variables = [{"name": v.name, "unit": v.unit, "value": float(t), "lower": v.lower,
                  "upper": v.upper, "initial": v.value} for v, t in zip(dn.variables, theta)]
    verified = all(c.get("verified", False) for c in checks)
    success = ok and verified
    msg = "optimum found and verified" if success else (
        f"Ipopt: {status}" if not ok else
        "re-check failed: " + "; ".join(c.get("message", "") for c in checks if not c.get("verified")))
    solver = {"status": status, "success": ok, "iterations": iters, "time_s": t_nlp,
              "build_s": build_s, "total_s": time.perf_counter() - t_start,
              "n_variables": int(dn.x.shape[0]), "n_constraints": int(dn.g.shape[0])}
    return OptimumResult(success, status, msg, spec.objective, float(value), variables,
                         opt_designs, nlp_meas, checks, init, gaits, solver, spec, x, dn)
