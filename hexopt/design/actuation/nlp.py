"""Optimal control of the leg actuation: the gait NLP with spline schedules as variables.

The problem, for one speed (docs/design.md, Optimal control of the actuation)::

    minimise    w_m rho + w_M C / C_0 + w_W W / W_0 + w_D D^2 / D_0^2
    over        the gait (touchdown state, nodes, stance durations), the B-spline
                coefficients of d_i, l_i (legs 1-3, mirrored to 4-6; or both tripods),
                optionally the feet b_1..b_3 and the stride frequency f
    subject to  periodicity, shooting, the liftoff guard and F_i >= 0 at every RK4 step
                (:class:`~hexopt.transcription.periodic.GaitNLP`);
                forces from zero at touchdown (the corrections vanish there);
                bounds on d_i, l_i and their rates at every node (hip inside the body);
                optionally: each force component within +-X of its Table 1 peak at every
                node (``force_band``), the RMS deviation D <= D_max, margin >= m_min,
                moment cost <= C_max, work <= W_max (epsilon constraints), <v> = target.

with rho the bound on the half-stride eigenvalue moduli (margin 1 - rho^2, the smooth
formulation of :mod:`hexopt.design.objectives`), C the coxa-femur moment cost, W the
positive actuator work and D the RMS force deviation (:mod:`~hexopt.design.actuation.terms`);
C_0, W_0, D_0 are their values at the paper's inputs.  Where W is minimised or bounded,
the positive parts of the six actuator powers at every node are variables u >= max(0, P)
(``P_l_positive``, ``P_d_positive``).  Ipopt works on the variables over their magnitudes
(:data:`SCALE_FLOOR`, :meth:`~hexopt.transcription.stack.GaitStack.scale_variables`).

It is built on the opened gait NLP: a :class:`GaitNLP` of the actuation model
(:func:`~hexopt.design.actuation.model.actuation_model`) whose coefficients, feet and
frequency are ``free`` entries of its parameter vector, inside a one-block
:class:`~hexopt.transcription.stack.GaitStack` that adds the lifted sensitivities, the root
factorisation and rho as variables and the terms above as named constraints.  Every bound
that an epsilon-constraint sweep moves (``rho``, ``max_moment_cost``, ``force_band``, ...)
is a per-solve bound (:meth:`ActuationNLP.solve`), so a Pareto front reuses one NLP.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.design import objectives as obj
from hexopt.design.actuation import terms as act
from hexopt.design.actuation.model import actuation_model, coefficient_names
from hexopt.params import Design, Params
from hexopt.transcription.periodic import GaitNLP, mean_speed
from hexopt.transcription.stack import GaitStack, StackBlock
from hexopt.transcription.terms import Constraint, Objective, Variable, entry_names

#: Objective terms that can be weighted.
TERMS = ("margin", "moment", "work", "force_deviation")
FEET = entry_names("feet")
#: Lower bound of the half-stride modulus bound rho.  At rho = 0 the root conditions
#: (:func:`~hexopt.design.objectives.deflated_root_conditions`) degenerate: they force
#: lam = b0 = 0 and leave b1, so the third eigenvalue -b1 is free.  With a bound of 0 every
#: maximum-margin solve ended there (rho ~ -1e-8) and its "margin" was whatever b1 was
#: (0.26 to 1.0, by start and rounding).
RHO_MIN = 0.05
#: The bound when the margin is maximised (rho then ends on it): at 0.05 the optimum is a
#: near-deadbeat gait (full-stride moduli ~0.002), whose finite-difference radius in the
#: replay is off by ~1e-3, the re-check's tolerance; at 0.1 by ~2e-4 (measured on
#: oc_max_margin).  Margins above 1 - 0.1^2 = 0.99 are therefore not told apart.
RHO_MIN_MAXIMISED = 0.1
#: Smallest variable scale of the solve (:meth:`GaitStack.scale_variables`), in SI units.
SCALE_FLOOR = 1e-4


@dataclass(frozen=True)
class ActuationSpec:
    """What the actuation problem optimises and within which bounds (SI units).

    Attributes
    ----------
    weights : tuple of (term, weight) pairs
        Objective: terms of :data:`TERMS`; one term alone is that objective (``margin``:
        maximise the margin, the others: minimise).
    n_basis : int
        Cubic B-spline basis functions over the half period (>= 4); n_basis - 1
        coefficients per leg and input are free (the first is zero: module
        :mod:`~hexopt.design.actuation.model`).
    independent : bool
        The two tripods get their own schedules (full-stride formulation; the margin is
        not available there yet).
    feet_lower_m, feet_upper_m : 3 (e1, e2) pairs or None
        Feet of legs 1-3 free within these bounds [m]; None keeps the design's.
    frequency_bounds_hz : (lo, hi) or None
        Stride frequency free within these bounds [Hz].
    coefficient_bound_m : float
        |coefficient| <= this [m] (a box that keeps Ipopt away from absurd schedules).
    hip_bounds_m : (lo, hi)
        d_i at every node [m]: the hip stays inside the body (about 45 mm long).
    rest_length_bounds_m : (lo, hi)
        l_i at every node [m].
    hip_rate_max_mps, rest_length_rate_max_mps : float
        |dd_i/dt|, |dl_i/dt| at every node [m/s].
    force_band : float or None
        Each body-frame force component within +-force_band of its Table 1 peak |A| of
        the measured pattern at the same stance time, at every node [-] (0.25 = 25 %).
    max_force_deviation : float or None
        RMS force deviation D <= this [-] (an L2 tracking bound).
    min_margin : float or None
        Stability margin 1 - spectral radius >= this [-].
    max_moment_cost : float or None
        Moment cost <= this [N^2 m^2 s] (epsilon constraint).
    max_work : float or None
        Positive work <= this [J] (epsilon constraint).
    target_speed_mps : float, "initial" or None
        <v> equal to this [m/s]; "initial": the paper's gait's <v> at the same design.
    work_eps_W : float
        Smoothing of max(0, P) in the work [W] where the work is only reported; where it
        is minimised or bounded above, max(0, P) are variables instead (docs/design.md).
    liftoff_margin_N : float
        The two legs that do not lift keep at least this force at liftoff [N].
    interior_force_min_N : float
        Every axial force at every RK4 step before liftoff is at least this [N] (2 % of
        the largest Table 1 amplitude).  F_i >= 0 alone lets a moment-minimising optimum
        park a force at zero inside the stance; there the true stride map has a corner (a
        small perturbation makes that leg lift early) and its Jacobian is not the NLP's.
    max_iter : int
    tol : float
    """

    weights: tuple = (("moment", 1.0),)
    n_basis: int = 6
    independent: bool = False
    feet_lower_m: tuple | None = None
    feet_upper_m: tuple | None = None
    frequency_bounds_hz: tuple | None = None
    coefficient_bound_m: float = 0.01
    hip_bounds_m: tuple = (-0.0225, 0.0225)
    rest_length_bounds_m: tuple = (0.001, 0.06)
    hip_rate_max_mps: float = 2.0
    rest_length_rate_max_mps: float = 2.0
    force_band: float | None = None
    max_force_deviation: float | None = None
    min_margin: float | None = None
    max_moment_cost: float | None = None
    max_work: float | None = None
    target_speed_mps: object = None
    work_eps_W: float = 1e-6
    liftoff_margin_N: float = 1e-4
    interior_force_min_N: float = 1e-4
    max_iter: int = 500
    tol: float = 1e-9

    def __post_init__(self):
        w = dict(self.weights)
        if not w or any(k not in TERMS for k in w):
            raise ValueError(f"weights {self.weights!r}: terms among {TERMS}")
        if any(not (v >= 0) for v in w.values()) or not any(v > 0 for v in w.values()):
            raise ValueError(f"weights {self.weights!r}: >= 0, one of them > 0")
        if (self.feet_lower_m is None) != (self.feet_upper_m is None):
            raise ValueError("feet_lower_m and feet_upper_m must be given together")
        if self.independent and self.uses_margin:
            raise ValueError("the margin needs mirrored tripods (independent: false)")
        if self.min_margin is not None and not self.min_margin <= 1.0 - RHO_MIN_MAXIMISED ** 2:
            raise ValueError(f"min_margin = {self.min_margin}: at most 1 - RHO_MIN_MAXIMISED^2"
                             f" = {1.0 - RHO_MIN_MAXIMISED ** 2}")
        if isinstance(self.target_speed_mps, str) and self.target_speed_mps != "initial":
            raise ValueError(f"target_speed_mps = {self.target_speed_mps!r}: a speed or 'initial'")

    @property
    def uses_margin(self) -> bool:
        return dict(self.weights).get("margin", 0) > 0 or self.min_margin is not None

    @property
    def objective_name(self) -> str:
        active = [k for k, v in self.weights if v > 0]
        return active[0] if len(active) == 1 else "weighted"


class ActuationNLP:
    """The optimal-control NLP of one speed (module docstring), built once.

    Parameters
    ----------
    params : Params
    design : Design
        Speed, frequency and starting feet.
    spec : ActuationSpec
    grid : StanceGrid
        Shooting grid of each stance (a grid without the kink node).
    lift : int
        Lifting leg (0-2 within the tripod) of each stance.
    w_gait : array
        The paper's gait at ``design``: a standard GaitNLP solution (no q) of the same
        formulation and grid, the initial guess.

    Attributes
    ----------
    stack : GaitStack
    nlp : GaitNLP
    x0 : ndarray
        Initial guess (the paper's inputs: coefficients zero).
    scales : dict
        ``moment``, ``work``, ``force_deviation_ms`` at the initial guess.
    build_s : float
    """

    def __init__(self, params: Params, design: Design, spec: ActuationSpec, grid, lift: int,
                 w_gait, target_speed=None):
        t0 = time.perf_counter()
        if grid.kink:
            raise ValueError("free actuation needs a stance shorter than pi/Omega (no kink node)")
        self.params, self.design, self.spec = params, design, spec
        #: lower bound of rho (:data:`RHO_MIN`, :data:`RHO_MIN_MAXIMISED`)
        self.rho_floor = RHO_MIN_MAXIMISED if dict(spec.weights).get("margin", 0) > 0 else RHO_MIN
        harmonics, convention = params.structure_key()
        mdl = actuation_model(harmonics, convention, spec.n_basis, spec.independent)
        self.mdl = mdl
        self.coefficients = coefficient_names(spec.n_basis, spec.independent)
        free = self.coefficients + (FEET if spec.feet_lower_m is not None else ()) \
            + (("f_hz",) if spec.frequency_bounds_hz is not None else ())
        formulation = "full" if spec.independent else "symmetric"
        grids = (grid,) * (2 if spec.independent else 1)
        nlp = GaitNLP(mdl, formulation, grids, free=free)
        self.nlp, self.lift = nlp, int(lift)
        self.p = mdl.layout.pack(params, design)
        values = [act.node_values(nlp, k) for k in range(len(grids))]
        self.values = values
        cost = act.moment_cost(nlp, values)
        work = work_smooth = act.positive_work(nlp, values, spec.work_eps_W)
        # Where the work is minimised or bounded above, its positive parts are variables
        # u >= 0, u >= P (exact at the optimum, no smoothing): the smoothed max has a
        # curvature of 1/eps at P = 0, and oc_min_work then took 343-393 Ipopt iterations.
        self.uses_power_slacks = (dict(spec.weights).get("work", 0) > 0
                                  or spec.max_work is not None)
        slacks = {}
        if self.uses_power_slacks:
            for part in ("P_l", "P_d"):
                slacks[part] = [ca.MX.sym(f"{part}_pos{k}", *values[k].P_l.shape)
                                for k in range(len(grids))]
            work = act._stride_integral(nlp, [
                replace(v, P_l=slacks["P_l"][k], P_d=slacks["P_d"][k])
                for k, v in enumerate(values)], lambda v: ca.sum1(v.P_l + v.P_d))
        work_nodes = act._stride_integral(nlp, values, lambda v: ca.sum1(
            ca.fmax(v.P_l, 0) + ca.fmax(v.P_d, 0)))
        dev_ms = act.force_deviation_ms(nlp, values)
        v_mean = mean_speed(nlp)
        outputs = {"moment_cost": cost, "work": work, "work_nodes": work_nodes,
                   "P_l": act.stacked(values, "P_l"), "P_d": act.stacked(values, "P_d"),
                   "force_deviation_ms": dev_ms, "mean_speed": v_mean,
                   "F_end": ca.vertcat(*[nlp.stance(k).F[:, -1] for k in range(len(grids))]),
                   "dev_max": ca.mmax(ca.fabs(ca.vertcat(act.stacked(values, "dev_x"),
                                                         act.stacked(values, "dev_y"))))}
        hsj = obj.HalfStrideJacobian(nlp, self.lift) if spec.uses_margin else None
        self.hsj = hsj
        if hsj is not None:
            outputs["DG"] = ca.vec(hsj.DG)
        # scales and the initial guess at the paper's inputs
        q0 = [0.0] * len(self.coefficients)
        if spec.feet_lower_m is not None:
            q0 += [float(v) for b in design.feet_of(params) for v in b]
        if spec.frequency_bounds_hz is not None:
            q0.append(float(design.f_hz))
        self.q0 = np.asarray(q0)
        w_own0 = np.r_[np.asarray(w_gait, float)[:nlp.w_own.shape[0] - len(q0)], self.q0]
        scale_fn = ca.Function("scales", [nlp.w, nlp.p_par],
                               [cost, work_smooth, dev_ms, v_mean])
        c0, wk0, d0, v0 = (float(v) for v in scale_fn(w_own0, self.p))
        if self.uses_power_slacks:  # the scale and the initial value: max(0, P) exactly
            wk0 = float(ca.Function("work0", [nlp.w, nlp.p_par], [work_nodes])(w_own0, self.p))
        self.scales = {"moment": c0, "work": wk0, "force_deviation_ms": max(d0, 1e-6),
                       "mean_speed": v0}
        self.initial_values = {"moment_cost": c0, "work": wk0, "force_deviation_ms": d0,
                               "mean_speed": v0}
        # variables, constraints, objective
        rho = ca.MX.sym("rho")
        variables, cons = [], []
        if hsj is not None:
            z = ca.MX.sym("z", 3)
            variables += [Variable("Y", hsj.Y), Variable("z", z)]
            cons.append(Constraint("sensitivity", hsj.residual, 0.0, 0.0))
            cons += obj.margin_constraints(rho, hsj.DG, "deflated", z)
        for part, u in slacks.items():
            u_all = ca.vertcat(*[ca.vec(x) for x in u])
            variables.append(Variable(f"{part}_positive", u_all, 0.0, math.inf))
            cons.append(Constraint(f"{part}_positive", u_all - act.stacked(values, part),
                                   0.0, math.inf))
        lo, hi = spec.hip_bounds_m
        cons.append(Constraint("hip", act.stacked(values, "d"), lo, hi))
        lo, hi = spec.rest_length_bounds_m
        cons.append(Constraint("rest_length", act.stacked(values, "l"), lo, hi))
        r = spec.hip_rate_max_mps
        cons.append(Constraint("hip_rate", act.stacked(values, "d_dot"), -r, r))
        r = spec.rest_length_rate_max_mps
        cons.append(Constraint("rest_length_rate", act.stacked(values, "l_dot"), -r, r))
        band = spec.force_band if spec.force_band is not None else math.inf
        cons.append(Constraint("force_band", ca.vertcat(act.stacked(values, "dev_x"),
                                                        act.stacked(values, "dev_y")),
                               -band, band))
        dmax = spec.max_force_deviation
        cons.append(Constraint("max_force_deviation", dev_ms, -math.inf,
                               dmax ** 2 if dmax is not None else math.inf))
        cons.append(Constraint("max_moment_cost", cost, -math.inf,
                               spec.max_moment_cost if spec.max_moment_cost is not None
                               else math.inf))
        cons.append(Constraint("max_work", work, -math.inf,
                               spec.max_work if spec.max_work is not None else math.inf))
        if spec.interior_force_min_N > 0:
            cons.append(Constraint("interior_force", ca.vertcat(*[
                ca.vec(nlp.stance(k).F[:, :-1]) for k in range(len(grids))]),
                spec.interior_force_min_N, math.inf))
        if spec.liftoff_margin_N > 0:
            others = [3 * k + j for k in range(len(grids)) for j in range(3) if j != self.lift]
            cons.append(Constraint("liftoff_margin", outputs["F_end"][others],
                                   spec.liftoff_margin_N, math.inf))
        if target_speed is not None:
            cons.append(Constraint("target_speed", v_mean, target_speed, target_speed))
        self.target_speed = target_speed
        bounds = {n: (-spec.coefficient_bound_m, spec.coefficient_bound_m)
                  for n in self.coefficients}
        if spec.feet_lower_m is not None:
            for i, name in enumerate(FEET):
                bounds[name] = (spec.feet_lower_m[i // 2][i % 2], spec.feet_upper_m[i // 2][i % 2])
        if spec.frequency_bounds_hz is not None:
            bounds["f_hz"] = tuple(spec.frequency_bounds_hz)
        block = StackBlock(nlp, self.p, (self.lift,) * len(grids), design.omega,
                           tuple(variables), tuple(cons), outputs, bounds)
        stack_vars = []
        if hsj is not None:
            hi = math.sqrt(1.0 - spec.min_margin) if spec.min_margin is not None else math.inf
            stack_vars.append(Variable("rho", rho, self.rho_floor, hi))
        w = dict(spec.weights)
        f = 0
        if w.get("margin", 0) > 0:
            f = f + w["margin"] * rho
        if w.get("moment", 0) > 0:
            f = f + w["moment"] * cost / self.scales["moment"]
        if w.get("work", 0) > 0:
            f = f + w["work"] * work / self.scales["work"]
        if w.get("force_deviation", 0) > 0:
            f = f + w["force_deviation"] * dev_ms / self.scales["force_deviation_ms"]
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": spec.tol, "ipopt.max_iter": spec.max_iter,
                "ipopt.mu_strategy": "adaptive",
                # f, g and grad f evaluate as the MX graph of the mapped calls: expanding it
                # to SX took 0.7-1.7 s of each solver's build for no gain in Ipopt's time
                # (oc_max_margin: the same iterates bit for bit).  The Hessian and the
                # constraint Jacobian are assembled interval by interval (``calls``,
                # docs/design.md).
                "expand": False}
        calls = nlp.calls + (hsj.calls if hsj is not None else [])
        self.stack = GaitStack([block], stack_vars, [Objective("objective", f)], options=opts,
                               calls=calls)
        self.w_index = self.stack.block_index[0]["w"]
        self.x0 = self.initial_guess(w_own0)
        # Ipopt on x / D, D the magnitudes at the paper's gait: measured on the three
        # problem files, 39 instead of 205 iterations for oc_min_moment, 343 instead of 393
        # for oc_min_work; at a floor of 1e-3 oc_min_work no longer converges
        self.stack.scale_variables(self.x0, SCALE_FLOOR)
        self.build_s = time.perf_counter() - t0

    # -- guesses and measures -------------------------------------------------------------
    def initial_guess(self, w_own, rho_factor=1.02) -> np.ndarray:
        """Stack decision vector from the block's own variables ``w_own`` (GaitNLP layout)."""
        st = self.stack
        x = np.zeros(st.x.shape[0])
        x[self.w_index] = w_own
        if self.uses_power_slacks:
            out = st.evaluate(x)
            for part in ("P_l", "P_d"):
                x[st.block_index[0][f"{part}_positive"]] = np.maximum(
                    0.0, np.asarray(out[f"{part}[0]"]).ravel())
        if self.hsj is not None:
            Y = self.hsj.initial_Y(self.nlp, self.nlp.p_par, w_own, self.p)
            x[st.block_index[0]["Y"]] = Y.ravel(order="F")
            DG = np.asarray(st.evaluate(x)["DG[0]"]).reshape(3, 3, order="F")
            x[st.block_index[0]["z"]] = obj.deflation_start(DG)
            x[st.index["rho"]] = rho_factor * np.abs(np.linalg.eigvals(DG)).max()
        return x

    def margin_bounds(self, min_margin: float) -> dict:
        """Per-solve bounds (:meth:`solve`) for margin >= ``min_margin`` (an epsilon
        constraint of a front)."""
        return {"rho": (self.rho_floor, math.sqrt(1.0 - min_margin))}

    def solve(self, x0=None, bounds=None):
        """Ipopt from ``x0`` (default :attr:`x0`); ``bounds`` replace named bounds for this
        solve (``"rho"``, or ``(0, name)`` for a constraint: ``(0, "force_band")``)."""
        return self.stack.solve(self.x0 if x0 is None else x0, bounds)

    def w_own(self, x) -> np.ndarray:
        return np.asarray(x, float)[self.w_index]

    def p_at(self, x) -> np.ndarray:
        """The parameter vector the dynamics see at solution ``x``."""
        w = self.w_own(x)
        return self.nlp.p_value(self.p, w[self.nlp.index["q"]])

    def measures(self, x) -> dict:
        """The NLP's numbers at ``x``: margin, moment cost, work, force deviation, gait."""
        out = self.stack.evaluate(x)
        w = self.w_own(x)
        s0, stances, q = self.nlp.unpack(w)
        m = {"moment_cost_N2m2s": out["moment_cost[0]"], "work_J": out["work[0]"],
             "work_nodes_J": out["work_nodes[0]"],
             "force_deviation": math.sqrt(max(out["force_deviation_ms[0]"], 0.0)),
             "force_deviation_max": out["dev_max[0]"],
             "mean_speed": out["mean_speed[0]"],
             "stance_durations_s": [T for _, T in stances],
             "touchdown_state": [float(v) for v in s0]}
        if self.hsj is not None:
            lam = np.linalg.eigvals(np.asarray(out["DG[0]"]).reshape(3, 3, order="F"))
            mods = np.sort(np.abs(lam) ** 2)[::-1]
            m.update(spectral_radius=float(mods[0]), margin=float(1 - mods[0]),
                     eigenvalue_moduli=[float(v) for v in mods])
        return m

    def variables(self, x) -> list:
        """Every free variable: ``name``, ``unit``, ``value``, ``initial``."""
        w = self.w_own(x)
        q = w[self.nlp.index["q"]]
        return [{"name": n, "unit": self.mdl.layout.unit(n), "value": float(v),
                 "initial": float(v0)}
                for n, v, v0 in zip(self.nlp.variable_names, q, self.q0)]


def initial_gait(params, design, options: SolverOptions | None = None, independent=False):
    """The paper's gait at ``design`` (the initial guess), unverified."""
    opts = replace(options or SolverOptions(), verify=False)
    return solve_gait(params, design, opts, formulation="full" if independent else "symmetric")


def build(params: Params, design: Design, spec: ActuationSpec,
          options: SolverOptions | None = None, gait=None) -> ActuationNLP:
    """The :class:`ActuationNLP` at ``design``, started from the paper's gait there."""
    gait = gait or initial_gait(params, design, options, spec.independent)
    if not gait.success:
        raise ValueError(f"no gait with the paper's inputs at V_des = {design.V_des} m/s: "
                         f"{gait.message}")
    target = spec.target_speed_mps
    if target == "initial":
        target = float(gait.mean_speed)
    lift = (gait.liftoff_legs[0] - 1) % 3
    return ActuationNLP(params, design, spec, gait.grids[0], lift, gait.nlp_result.w, target)
