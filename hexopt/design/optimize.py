"""Optimal designs: periodic-gait NLPs of one or several speeds stacked into one Ipopt problem.

A design optimisation chooses numbers that are fixed entries of the parameter vector ``p``
in a gait solve -- foot placements (``feet``), the stride frequency (``f_hz``), hip shifts
(``d_shift``, ``d_shift_l``), named by :data:`~hexopt.params.LAYOUT` -- together with every
gait variable, in one NLP:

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

GaitNLP has no slot for decision variables other than entries of p, so each block reuses
the symbolic graph of one GaitNLP: its primitives (z0, nodes, T, q and the NLP parameter p)
are replaced by ``casadi.graph_substitute`` with fresh variables, ``q = q_k(theta)`` and the
numbers of p_k.  The patch to periodic.py that would make this direct is
:data:`GAITNLP_PATCH`.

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
from hexopt.params import LAYOUT, Design, Params

OBJECTIVES = ("min_moment", "min_peak_moment", "max_margin")
#: Lower bound of the half-stride radius bound rho.
RHO_MIN = 0.0
MARGIN_FORMS = ("deflated", "jury")

#: What periodic.py would need so that this module could use GaitNLP directly.
GAITNLP_PATCH = """\
GaitNLP.__init__(..., n_aux=0, q_map=None, build_solver=True):
  * n_aux: append an MX symbol y (n_aux,) to w after q, exposed as nlp.sym["y"], with
    solve(..., y_bounds=None) passing its bounds;
  * q_map(q) -> list of p entries, so that one design variable can set several entries
    (hip shifts in d_shift and d_shift_l) or follow a law across speeds;
  * expose the NLP parameter symbol as nlp.sym["p_par"] (found here with ca.symvar);
  * when index 1 (Omega) is free, bound T Omega / pi instead of T (the T bounds are now
    computed once from the initial Omega);
  * build_solver=False to get the symbolic NLP without compiling an nlpsol that a
    stacked problem never uses."""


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
    ``entries(theta, k) -> {entry name of p: expression}`` where ``theta`` holds this term's
    variables (CasADi or numpy) and ``k`` is the block (speed) index.
    """

    variables: list

    def entries(self, theta, k) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError


class FeetTerm(Term):
    """Foot touchdown points b_1..b_3 (e1, e2) [m] shared by every speed (``feet`` of p)."""

    def __init__(self, initial, lower, upper):
        self.variables = [Variable(f"b{i + 1}_e{j + 1}", "m", float(lower[i][j]),
                                   float(upper[i][j]), float(initial[i][j]))
                          for i in range(3) for j in range(2)]

    def entries(self, theta, k):
        return {name: theta[i] for i, name in enumerate(LAYOUT.parameter("feet").entries)}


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
        return {name: self.nominal[i] + theta[i] * self.excess[k]
                for i, name in enumerate(LAYOUT.parameter("feet").entries)}


class FrequencyTerm(Term):
    """One free stride frequency f_k [Hz] per speed (``f_hz`` of p)."""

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
    """Constant hip shifts along e2 of legs 1-3 [m] (``d_shift``); ``d_shift_l`` follows if wanted."""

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

class _Block:
    """Symbolic pieces of one symmetric gait NLP, shared by every speed with its grid.

    ``nlp`` is a GaitNLP with the design entries ``free`` of p as its ``q``; the other
    attributes are MX expressions of its primitives (``prims``: z0, nodes, T, q, the NLP
    parameter p) and of the lifted sensitivities ``hsj.Y``.
    """

    def __init__(self, mdl, grid, free, lift):
        from hexopt.transcription.periodic import GaitNLP
        self.nlp = nlp = GaitNLP(mdl, "symmetric", (grid,), free=free)
        self.grid, self.lift = grid, lift
        self.p_par = next(s for s in ca.symvar(nlp.sym["p"]) if s.name() == "p")
        self.w_prims = ca.symvar(nlp.w)            # [z0, nodes0, T0, q] in layout order
        self.hsj = obj.HalfStrideJacobian(nlp, lift)
        T = nlp.sym["stances"][0]["T"]
        self.exprs = dict(g=nlp.g, sens=self.hsj.residual, DG=ca.vec(self.hsj.DG),
                          cost=obj.stride_moment_cost(nlp),
                          Mj=ca.vec(obj.node_joint_moments(nlp)),
                          v=obj.mean_speed(nlp), phase=T * mdl.omega(nlp.sym["p"]) / math.pi,
                          F_end=nlp.sym["stances"][0]["F"][:, -1])
        self.n_w = nlp.w.shape[0] - len(nlp.free)
        self.n_Y = self.hsj.Y.numel()

    def instance(self, k, q, p):
        """Copies of the expressions for block ``k``: fresh gait variables, q = ``q``, p = ``p``."""
        w = ca.MX.sym(f"w{k}", self.n_w)
        Y = ca.MX.sym(f"Y{k}", self.n_Y)
        defs, off = [], 0
        for prim in self.w_prims[:-1]:
            m = prim.numel()
            defs.append(ca.reshape(w[off:off + m], prim.shape[0], prim.shape[1]))
            off += m
        keys = list(self.exprs)
        new = ca.graph_substitute([self.exprs[key] for key in keys],
                                  self.w_prims + [self.p_par, self.hsj.Y],
                                  defs + [q, ca.DM(p), ca.reshape(Y, 6, self.n_Y // 6)])
        return w, Y, dict(zip(keys, new))

    def initial_Y(self, w, q, p):
        return self.hsj.initial_Y(self.nlp, self.p_par, np.concatenate([w, q]), p).ravel(order="F")


@functools.lru_cache(maxsize=32)
def _block(mdl, grid, free, lift):
    return _Block(mdl, grid, free, lift)


class DesignNLP:
    """Several symmetric gait NLPs (one per speed) sharing design variables.

    Decision vector: ``[w_1, Y_1, ..., w_K, Y_K, theta, y]`` with ``w_k`` the gait variables
    of block k (GaitNLP layout without q), ``Y_k`` its lifted sensitivities
    (:class:`~hexopt.design.objectives.HalfStrideJacobian`, only when the margin enters),
    ``theta`` the design variables and ``y`` the auxiliary rho and/or peak.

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
        :func:`~hexopt.design.objectives.deflated_root_conditions` (default) or
        :func:`~hexopt.design.objectives.jury_conditions`.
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
        K = len(self.designs)
        self.variables = [v for t in self.terms for v in t.variables]
        theta = ca.MX.sym("theta", len(self.variables))
        self.free = tuple(sorted({name for t, th in zip(self.terms, self._split(theta))
                                  for k in range(K) for name in t.entries(th, k)},
                                 key=mdl.layout.indices))
        self.omega_free = "f_hz" in self.free
        self.use_rho = objective == "max_margin" or min_margin is not None
        use_peak = objective == "min_peak_moment"
        rho, peak = ca.MX.sym("rho"), ca.MX.sym("peak")
        x, g, lbg, ubg, costs = [], [], [], [], []
        self.blocks, self.p_base, self.w_index, self.out = [], [], [], []
        self.Y_index, self.z_index = [], []
        off = 0

        def add(expr, lo, hi):
            g.append(expr)
            n = expr.shape[0]
            lbg.append(np.broadcast_to(np.asarray(lo, float), (n,)))
            ubg.append(np.broadcast_to(np.asarray(hi, float), (n,)))

        for k, (design, grid, lift) in enumerate(zip(self.designs, grids, lifts)):
            blk = _block(mdl, grid, self.free, int(lift))
            pk = mdl.layout.pack(params, design)
            wk, Yk, e = blk.instance(k, self.q_expr(theta, k), pk)
            self.blocks.append(blk)
            self.p_base.append(pk)
            x.append(wk)
            self.w_index.append(slice(off, off + blk.n_w))
            off += blk.n_w
            if self.use_rho:
                nz = 3 if margin_form == "deflated" else 0
                zk = ca.MX.sym(f"z{k}", nz)            # real root and quadratic factor
                x += [Yk, zk]
                self.Y_index.append(slice(off, off + blk.n_Y))
                self.z_index.append(slice(off + blk.n_Y, off + blk.n_Y + nz))
                off += blk.n_Y + nz
            _, _, lg, ug = blk.nlp.bounds(design.omega, [int(lift)], None)
            add(e["g"], lg, ug)
            if self.omega_free:
                # The stance must stay on its side of the kink as Omega moves.
                add(e["phase"], 1.0 if grid.kink else 0.2, 2.0 if grid.kink else 1.0)
            if self.use_rho:
                add(e["sens"], 0.0, 0.0)
                a2, a1, a0 = obj.charpoly3(ca.reshape(e["DG"], 3, 3))
                if margin_form == "deflated":
                    eq, ineq = obj.deflated_root_conditions(rho, a2, a1, a0, zk[0], zk[1], zk[2])
                    add(eq, 0.0, 0.0)
                    add(ineq, 0.0, np.inf)
                else:
                    add(obj.jury_conditions(rho, a2, a1, a0), 0.0, np.inf)
            if use_peak:
                Ms = e["Mj"] / scales["peak"]
                add(peak - Ms, 0.0, np.inf)
                add(peak + Ms, 0.0, np.inf)
            if liftoff_margin > 0:
                # Keep the other two legs loaded at liftoff: a second force reaching zero
                # there is a corner of the stride map, where no margin means anything.
                others = [j for j in range(3) if j != int(lift)]
                add(e["F_end"][others], liftoff_margin, np.inf)
            if target_speed is not None:
                add(e["v"], target_speed, target_speed)
            costs.append(e["cost"])
            self.out.append(e)
        x.append(theta)
        self.theta_index = slice(off, off + len(self.variables))
        off += len(self.variables)
        self.rho_index = self.peak_index = None
        if self.use_rho:
            x.append(rho)
            self.rho_index, off = off, off + 1
        if use_peak:
            x.append(peak)
            self.peak_index, off = off, off + 1
        self.x = ca.vertcat(*x)
        f = {"max_margin": rho, "min_moment": sum(costs) / scales["cost"],
             "min_peak_moment": peak}[objective]
        self.g = ca.vertcat(*g)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-9, "ipopt.max_iter": 500, "ipopt.mu_strategy": "adaptive"}
        if hessian != "exact":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        opts.update({f"ipopt.{k}": v for k, v in (ipopt or {}).items()})
        self.solver = ca.nlpsol("design", "ipopt", {"x": self.x, "f": f, "g": self.g}, opts)
        self.eval = ca.Function("design_eval", [self.x], [ca.vertcat(*[
            ca.vertcat(e["DG"] if self.use_rho else ca.DM.zeros(9), e["cost"], e["v"])
            for e in self.out])] + [e["Mj"] for e in self.out])
        self.build_s = time.perf_counter() - t0

    def _split(self, theta):
        out, off = [], 0
        for t in self.terms:
            out.append(theta[off:off + len(t.variables)])
            off += len(t.variables)
        return out

    def q_expr(self, theta, k):
        """Free entries of block k's ``p`` (in ``self.free`` order) from the design vector."""
        ent = {}
        for t, th in zip(self.terms, self._split(theta)):
            ent.update(t.entries(th, k))
        base = LAYOUT.entry_values(LAYOUT.pack(self.params, self.designs[k]))
        vals = [ent.get(name, base[name]) for name in self.free]
        if isinstance(theta, ca.MX):
            return ca.vertcat(*vals)
        return np.array([float(v) for v in vals])

    def p_of(self, theta, k):
        """Full numeric parameter vector of block k at design values ``theta``."""
        p = np.array(self.p_base[k], float)
        p[LAYOUT.indices(self.free)] = self.q_expr(np.asarray(theta, float), k)
        return p

    def design_of(self, theta, k) -> Design:
        """The :class:`Design` of block k at design values ``theta``."""
        pv = LAYOUT.view(self.p_of(theta, k))
        d = self.designs[k]
        shift, shift_l = np.array(pv.d_shift, float), np.array(pv.d_shift_l, float)
        follows = bool(np.allclose(shift_l, shift)) if np.any(shift) else d.l_follows_shift
        return Design(V_des=d.V_des, f_hz=float(pv.f_hz),
                      feet=tuple((float(e1), float(e2)) for e1, e2 in pv.feet),
                      d_shift=tuple(float(v) for v in shift), l_follows_shift=follows)

    def initial_guess(self, ws, peak0=1.0, theta=None, rho_factor=1.02):
        """Decision vector from each block's gait variables ``ws`` (GaitNLP layout, no q).

        The lifted sensitivities follow by forward recursion, the root factorisation and
        rho (``rho_factor`` times the largest half-stride eigenvalue modulus) from DG there.
        """
        if theta is None:
            theta = np.array([np.clip(v.value, v.lower, v.upper) for v in self.variables])
        x = np.zeros(self.x.shape[0])
        for k, blk in enumerate(self.blocks):
            w = np.asarray(ws[k], float)[:blk.n_w]
            x[self.w_index[k]] = w
            if self.use_rho:
                x[self.Y_index[k]] = blk.initial_Y(w, self.q_expr(theta, k), self.p_base[k])
        x[self.theta_index] = theta
        if self.use_rho:
            vals = np.asarray(self.eval(x)[0]).ravel()
            radius = 0.0
            for k in range(len(self.blocks)):
                DG = vals[11 * k:11 * k + 9].reshape(3, 3, order="F")
                if self.z_index[k].stop > self.z_index[k].start:
                    x[self.z_index[k]] = obj.deflation_start(DG)
                radius = max(radius, np.abs(np.linalg.eigvals(DG)).max())
            x[self.rho_index] = rho_factor * radius
        if self.peak_index is not None:
            x[self.peak_index] = peak0
        return x

    def bounds(self):
        """``(lbx, ubx)`` of the stacked decision vector."""
        lbx, ubx = np.full(self.x.shape[0], -np.inf), np.full(self.x.shape[0], np.inf)
        for k, blk in enumerate(self.blocks):
            lx, ux, _, _ = blk.nlp.bounds(self.designs[k].omega, [blk.lift], None)
            lx, ux = lx[:blk.n_w], ux[:blk.n_w]
            if self.omega_free:
                iT = blk.nlp.index["T0"]
                lx[iT], ux[iT] = 1e-4, np.inf
            lbx[self.w_index[k]], ubx[self.w_index[k]] = lx, ux
        lbx[self.theta_index] = [v.lower for v in self.variables]
        ubx[self.theta_index] = [v.upper for v in self.variables]
        if self.rho_index is not None:
            lbx[self.rho_index] = RHO_MIN
            if self.min_margin is not None:
                ubx[self.rho_index] = math.sqrt(1.0 - self.min_margin)
        if self.peak_index is not None:
            lbx[self.peak_index] = 0.0
        return lbx, ubx

    def solve(self, x0):
        """Run Ipopt from ``x0``: ``(x, f, success, status, iterations, time_s)``."""
        lbx, ubx = self.bounds()
        t = time.perf_counter()
        sol = self.solver(x0=np.clip(x0, lbx, ubx), lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        st = self.solver.stats()
        return (np.asarray(sol["x"]).ravel(), float(sol["f"]), bool(st["success"]),
                st["return_status"], int(st.get("iter_count", -1)), time.perf_counter() - t)

    def measures(self, x):
        """Per-block measures from the NLP at decision vector ``x``."""
        res = self.eval(x)
        vals = np.asarray(res[0]).ravel()
        out = []
        for k in range(len(self.blocks)):
            row = vals[11 * k:11 * k + 11]
            m = {"V_des": self.designs[k].V_des, "moment_cost_N2m2s": float(row[9]),
                 "mean_speed": float(row[10]),
                 "peak_joint_N_m": float(np.max(np.abs(np.asarray(res[1 + k]))))}
            if self.use_rho:
                lam = np.linalg.eigvals(row[:9].reshape(3, 3, order="F"))
                mods = np.sort(np.abs(lam) ** 2)[::-1]
                m.update(spectral_radius=float(mods[0]), margin=float(1 - mods[0]),
                         eigenvalue_moduli=[float(v) for v in mods],
                         half_stride_eigenvalues=[[float(z.real), float(z.imag)] for z in lam])
            out.append(m)
        return out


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
    s0, stances, _ = nlp.unpack(np.concatenate([w, np.zeros(len(nlp.free))]))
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
        blk = dn.blocks[k]
        near = _guess_gait(params, d, blk.nlp, x[dn.w_index[k]], blk.lift)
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
