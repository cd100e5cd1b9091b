"""The periodic-gait NLP: P(x) = x as equality constraints of a multiple-shooting NLP.

Two formulations (docs/design.md, Conventions; reduced coordinates: the touchdown COM is at
the origin; translation never enters):

``symmetric`` (straight gaits): one left stance whose liftoff state, reflected by
S = diag(-1, 1, -1, -1, 1, -1), equals the touchdown state in (theta, xdot, ydot,
thetadot).

``full`` (any gait, circling included): left then right stance, theta0 = 0 fixed (gauge),
periodic in body-frame velocity and yaw rate; the heading change per stride is free.

Decision vector
---------------
In order (``nlp.index[name]`` is the slice or position of each named block)::

    w = [z0,                        # touchdown unknowns: (theta0, xdot0, ydot0, thetadot0)
                                    #   symmetric, (xdot0, ydot0, thetadot0) full
         nodes0 (6 n_0), T0,        # stance 0: states at the interval ends, column major
                                    #   (vec of a (6, n_0) matrix), duration [s]
         nodes1 (6 n_1), T1,        # stance 1 (full only)
         u_<c>_0 (n_c (n_0 + 1)),   # controls, one value per shooting node (touchdown
         u_<c>_1 ...,               #   node included) per stance, column major: for each
                                    #   control c in order, then each stance
         q]                         # design variables, in order: the entries named by
                                    #   ``free``, then the variables of ``design``

With no controls and no design variables ``w`` is just the gait variables.  ``q`` is absent
from ``w`` when it is a symbol shared with other blocks (``design_symbol``, see
:class:`~hexopt.transcription.stack.GaitStack`); ``nlp.w`` then still ends with it (all the
symbols the expressions depend on besides the NLP parameter) and ``nlp.w_own`` is the
block's share of a stacked decision vector.

Parameters
----------
The NLP parameter ``p_par`` (``nlp.p_par``) is the model's parameter vector. Design
variables replace entries of it by name: ``free=("b1_e1", "f_hz")`` or whole parameters
``free=("feet",)`` (names of :data:`hexopt.params.LAYOUT`) make those entries decision
variables; a :class:`~hexopt.transcription.terms.DesignMap` introduces new named
variables and says which entries they set (one variable may set several entries, e.g. a
hip shift in both ``d_shift1`` and ``d_shift_l1``). The parameter expression the
dynamics see is ``nlp.p``. Entry names are translated to positions of ``p`` in one
function, :func:`hexopt.transcription.terms.p_slot`.

Constraints
-----------
``g`` = [shooting residuals of every stance, periodicity, all axial forces at every RK4
step (>= 0, the liftoff-state forces last in each stance), the phase of each stance when
the stride frequency is a design variable, then the named
:class:`~hexopt.transcription.terms.Constraint` terms in the order given].  The lifting
leg j of each stance is chosen at solve time by the bounds: its liftoff force has
lbg = ubg = 0 (the guard F_j(T) = 0), the others 0 <= F.  The bounds of
any named term or variable can be replaced for one solve (``solve(..., bounds={name: (lo,
hi)})``); the NLP itself is never changed by a solve.

Objective
---------
The sum of the weighted named :class:`~hexopt.transcription.terms.Objective` terms (zero
without any).

Outputs
-------
Named expressions (``outputs={"mean_speed": ...}``) are compiled once into one function
of ``(w, p_par)`` and evaluated on every solution (``result.outputs[name]``).

Newton path
-----------
Without design variables, controls, objectives or constraints the NLP is square (as many
equations as unknowns) and its objective is zero, so a solution with every force
inequality inactive is just a root of the equations.  :meth:`GaitNLP.solve` then first
tries Newton's method on the condensed equations (single shooting over the stances: the
nodes follow from the touchdown state and the durations, leaving the periodicity and the
guards, 5 equations in 5 unknowns) with a compiled residual and exact Jacobian; the root is
accepted only if every other force is >= 0 and the durations are within their bounds, so
it is the solution Ipopt would find (to its tolerance), with zero multipliers.  Otherwise,
or with ``newton=False``, Ipopt solves the full NLP.

Compilation
-----------
The nlpsol is built at the first Ipopt solve (a block used only inside a
:class:`~hexopt.transcription.stack.GaitStack` never builds one). Ipopt evaluates the
NLP's functions uncompiled until :meth:`GaitNLP.compile` replaces them by C code
compiled with gcc (bitwise the same results; ~30 s of gcc once per NLP structure, then
cached). Ipopt's own linear algebra dominates its iterations, so this gains only
1.2-1.5x: it is not done automatically, except that an NLP whose library is in the disk
cache already loads it at its first Ipopt solve.

Example
-------
A design variable and an objective added by the caller::

    nlp = GaitNLP(mdl, "symmetric", (grid,), free=("k_N_per_m",),
                  objectives=[Objective("duration", lambda n: n.stance(0).T)],
                  outputs={"mean_speed": mean_speed})
    res = nlp.solve(p, [lift], w0, bounds={"k_N_per_m": (0.5, 2.0)})
    res.outputs["mean_speed"]
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexopt import compiled
from hexopt.compiled import LazyFunction
from hexopt.interrupt import interruptible
from hexopt.model.dynamics import Model, recipe_of
from hexopt.numerics.newton import Damping, newton
from hexopt.transcription.shooting import (StanceGrid, compile_flags, shoot_forward,
                                          shoot_stance)
from hexopt.transcription.terms import (INF, Constraint, ControlHook, DesignMap, Outputs,
                                        build_term, entry_names, p_read, p_slot,
                                        shoot_controlled)

#: Ipopt time [s] one NLP may take uncompiled, summed over the runs that solved it (the
#: cache's tally, :func:`hexopt.compiled.add_uncompiled_time`), before policy ``auto``
#: compiles it.  Summed over runs, not per process: each circling-gap speed's worker spent
#: 7 s on one NLP, below the threshold, in every run, and so never had it compiled.
IPOPT_COMPILE_AFTER_S = 10.0

#: Seconds after which an NLP whose detached build found the slot busy (another gait NLP
#: was being built, or :data:`~hexopt.compiled.MAX_BACKGROUND_BUILDS` builds ran) asks
#: again.  Asked only once per process, the builds after a change of the model's code came
#: one per run (three ``hexopt reproduce`` runs left 10 NLPs with 10-75 s of uncompiled
#: Ipopt each and no library); asked every 30 s, an NLP whose solves all fall within 25 s
#: (the circling gap's seeded search) still missed its turn.  A request costs 0.6 ms.
BUILD_RETRY_S = 5.0

#: gcc flags of the gait NLP's library (read at each build, and part of its cache key).
GAIT_NLP_FLAGS = compiled.DEFAULT_FLAGS


@dataclass
class NLPResult:
    """Raw result of one NLP solve.

    Attributes
    ----------
    w : ndarray
        Optimal decision vector (layout in the module docstring).
    lam_g, lam_x : ndarray
        Multipliers, for warm starts.
    success : bool
    status : str
        Ipopt's return status.
    iterations : int
    time_s : float
        Wall time of the solver call [s].
    f : float
        Objective value.
    g : ndarray
        Constraint values.
    method : {"ipopt", "newton"}
        Which solver produced ``w`` (see the module docstring).
    outputs : dict
        The NLP's registered outputs at ``w`` (name -> float or array).
    constraints : dict
        Values of the named constraints at ``w``.
    """

    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    success: bool
    status: str
    iterations: int
    time_s: float
    f: float = 0.0
    g: np.ndarray = field(default_factory=lambda: np.zeros(0))
    method: str = "ipopt"
    outputs: dict = field(default_factory=dict)
    constraints: dict = field(default_factory=dict)


def periodicity(formulation, s0, end):
    """Periodicity residual of the touchdown state ``s0`` and the stride's last state ``end``.

    ``symmetric``: the reflected liftoff state equals ``s0`` in (theta, xdot, ydot,
    thetadot); ``full``: body-frame velocity and yaw rate repeat after the stride.
    """
    if formulation == "symmetric":
        return ca.vertcat(-end[2] - s0[2], -end[3] - s0[3], end[4] - s0[4], -end[5] - s0[5])
    c, s = ca.cos(end[2]), ca.sin(end[2])
    return ca.vertcat(c * end[3] + s * end[4] - s0[3], -s * end[3] + c * end[4] - s0[4],
                      end[5] - s0[5])


def _touchdown(formulation, z0):
    return ca.vertcat(0, 0, z0) if formulation == "symmetric" else ca.vertcat(0, 0, 0, z0)


def condensed_expressions(mdl: Model, formulation: str, grids: tuple, z, p, e):
    """The residual ``r``, ``nodes`` and ``F`` of :func:`condensed_function` as expressions
    of the symbols ``z``, ``p``, ``e`` (shapes as there).

    Functions that differentiate the gait equations further (in p, or another output)
    build on these expressions, not on a call of :func:`condensed_function`: a call node
    is differentiated as a whole, all its outputs and their derivatives (J's: second
    derivatives of the flow), which made such a function five times the C code and eight
    times slower to evaluate, with the same numbers.
    """
    nz = 4 if formulation == "symmetric" else 3
    s0 = _touchdown(formulation, z[:nz])
    s, sigma, nodes, forces, guards = s0, 1.0, [], [], []
    for k, grid in enumerate(grids):
        nk, Fk = shoot_forward(mdl, grid, s, z[nz + k], sigma, p)
        nodes.append(nk)
        forces.append(Fk)
        guards.append(ca.dot(e[3 * k:3 * k + 3], Fk[:, -1]))
        s, sigma = nk[:, -1], -sigma
    r = ca.vertcat(periodicity(formulation, s0, s), *guards)
    return r, ca.horzcat(*nodes), ca.horzcat(*forces)


def condensed_symbols(mdl: Model, formulation: str, grids: tuple):
    """Fresh MX symbols ``(z, p, e)`` of the condensed equations of ``grids``."""
    nz = 4 if formulation == "symmetric" else 3
    ns = len(grids)
    return ca.MX.sym("z", nz + ns), mdl.layout.sym("p", "MX"), ca.MX.sym("e", 3 * ns)


@functools.lru_cache(maxsize=None)
def condensed_function(mdl: Model, formulation: str, grids: tuple) -> ca.Function:
    """The gait equations with the nodes eliminated by single shooting.

    ``(z, p, e) -> (r, J, nodes, F)`` with ``z = [z0, T_0, ..., T_{n-1}]`` (the touchdown
    unknowns of the formulation, then the stance durations [s]), ``e`` the one-hot
    selectors (3 per stance) of the lifting legs, ``r = [periodicity; guards]`` (a square
    system), ``J = dr/dz`` exact, ``nodes`` (6, total intervals) and ``F`` (3, total RK4
    steps) of all stances side by side, laid out as in :func:`shoot_stance`.
    """
    z, p, e = condensed_symbols(mdl, formulation, grids)
    r, nodes, forces = condensed_expressions(mdl, formulation, grids, z, p, e)
    return ca.Function(f"gait_newton_{formulation}", [z, p, e],
                       [r, ca.jacobian(r, z), nodes, forces],
                       ["z", "p", "e"], ["r", "J", "nodes", "F"])


@functools.lru_cache(maxsize=None)
def newton_function(mdl: Model, formulation: str, grids: tuple) -> LazyFunction:
    """:func:`condensed_function` for numeric use, compiled to C when worthwhile (one per
    structure and process, so its call count decides when to compile; -O0 for many
    stances, :func:`~hexopt.transcription.shooting.compile_flags`)."""
    return compiled.lazy_function(lambda: condensed_function(mdl, formulation, grids),
                                  f"gait_newton_{formulation}",
                                  recipe_of(mdl, formulation, repr(tuple(grids))),
                                  flags=compile_flags(grids))


@dataclass(frozen=True)
class Stance:
    """Symbolic pieces of one stance (:meth:`GaitNLP.stance`).

    Attributes
    ----------
    s0 : MX (6,)
        State at touchdown (anchors the feet).
    nodes : MX (6, n)
        States at the interval ends; the last column is the liftoff state.
    T : MX
        Duration [s].
    F : MX (3, n * substeps)
        Axial leg forces [N] at every RK4 step end; the last column is at liftoff.
    sigma : float
        +1 left tripod, -1 right.
    grid : StanceGrid
    u : dict
        Control values by name, MX (size, n + 1) (node 0 is touchdown).
    """

    s0: object
    nodes: object
    T: object
    F: object
    sigma: float
    grid: StanceGrid
    u: dict

    def as_dict(self):
        return dict(s0=self.s0, nodes=self.nodes, T=self.T, F=self.F, sigma=self.sigma)


def mean_speed(nlp) -> ca.MX:
    """True mean speed <v> [m/s] of the gait (symbolic): the stride's chord / period.

    Symmetric: the half stride advances y_end (the mirrored right stance undoes x_end);
    full: hypot(x_end, y_end) of the stride / (T_L + T_R), as :class:`~hexopt.analysis.
    gait.Gait` measures it.
    """
    if nlp.formulation == "symmetric":
        st = nlp.stance(0)
        return st.nodes[1, -1] / st.T
    end = nlp.stance(len(nlp.grids) - 1).nodes[:, -1]
    return ca.sqrt(end[0] ** 2 + end[1] ** 2) / sum(nlp.durations)


def _ipopt_options(base, ipopt, hessian):
    opts = dict(base)
    if hessian != "exact":
        opts["ipopt.hessian_approximation"] = "limited-memory"
    opts.update({f"ipopt.{k}": v for k, v in (ipopt or {}).items()})
    return opts


GAIT_IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
              "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-9, "ipopt.max_iter": 200,
              "ipopt.mu_strategy": "adaptive"}


class GaitNLP:
    """The periodic-gait NLP: build once, solve many times; never changed by a solve.

    ``p`` has the entries that ``mdl.layout`` names, ``mdl.layout.pack(params, design)``.

    Parameters
    ----------
    mdl : Model
    formulation : {"symmetric", "full"}
    grids : tuple of StanceGrid
        One grid (symmetric) or two (full: left, right).
    free : sequence of str
        Layout names (entries such as ``"b1_e1"``, ``"f_hz"``, or whole parameters such as
        ``"feet"``) of the entries of ``p`` that become design variables, named by entry.
    design : DesignMap or None
        More design variables, each setting entries of ``p`` through an expression.
    design_symbol : MX or None
        Use this symbol (length of ``q``) as the design variables instead of a fresh one,
        to share them between blocks of a :class:`GaitStack`; ``q`` then leaves ``w_own``.
    controls : sequence of Control
        Time-varying controls on the shooting grid; they need ``hook``.
    hook : ControlHook or None
        How the controls enter the dynamics.
    objectives : sequence of Objective
    constraints : sequence of Constraint
    outputs : dict or None
        ``{name: expr(nlp) -> MX or MX}`` evaluated on every solution.
    ipopt : dict
        Ipopt options (without the ``ipopt.`` prefix).
    hessian : {"exact", "limited-memory"}
    newton : bool
        Try Newton's method on the condensed equations first when the NLP is square (see
        the module docstring).

    Attributes
    ----------
    w : MX
        Decision vector (module docstring); ``w_own`` the block's own share of it.
    g : MX
        Constraints.
    f : MX
        Objective.
    p_par : MX
        The NLP parameter (the model's parameter vector).
    p : MX
        The parameter vector the dynamics see (design variables substituted).
    q : MX
        The design variables; ``variable(name)`` one of them.
    index : dict
        Name -> slice or position in ``w``.
    constraint_index : dict
        Name -> slice in ``g`` of each named constraint (and ``"phase"``).
    sym : dict
        The same symbolic pieces as a dict (``s0``, ``stances`` (dicts), ``p``, ``q``,
        ``period``, ``p_par``), for code written against it.
    """

    def __init__(self, mdl: Model, formulation, grids, free=(), design: DesignMap | None = None,
                 design_symbol=None, controls=(), hook: ControlHook | None = None,
                 objectives=(), constraints=(), outputs=None, ipopt=None, hessian="exact",
                 newton=True):
        if formulation not in ("symmetric", "full"):
            raise ValueError(f"formulation must be 'symmetric' or 'full', not {formulation!r}")
        self.mdl, self.formulation, self.grids = mdl, formulation, tuple(grids)
        n_st = 2 if formulation == "full" else 1
        if len(self.grids) != n_st:
            raise ValueError(f"{formulation!r} needs {n_st} stance grid(s), got {len(self.grids)}")
        self.free = entry_names(free, mdl.layout)
        self.design = design
        self.controls = tuple(controls)
        self.hook = hook
        if self.controls and hook is None:
            raise ValueError("controls need a ControlHook saying how they enter the dynamics")
        self.objectives, self.constraints = tuple(objectives), tuple(constraints)
        self._ipopt, self._hessian, self._newton = ipopt, hessian, newton
        names = [(n, "free") for n in self.free] + \
            [(n, "design") for n in (design.names if design is not None else ())]
        seen = set()
        for n, _ in names:
            if n in seen:
                raise ValueError(f"design variable {n!r} given twice")
            seen.add(n)
        self.variable_names = tuple(n for n, _ in names)
        self.shared = design_symbol is not None
        self.p_par = mdl.layout.sym("p", "MX")
        if self.shared:
            if design_symbol.numel() != len(names):
                raise ValueError(f"design_symbol has {design_symbol.numel()} entries, "
                                 f"the design variables {len(names)}")
            q = design_symbol
        else:
            q = ca.MX.sym("q", len(names))
        self.q = q
        self._vars = {n: q[i] for i, n in enumerate(self.variable_names)}
        entries = {n: self._vars[n] for n in self.free}
        if design is not None:
            mapped = dict(design.entries({n: self._vars[n] for n in design.names}))
            clash = set(mapped) & set(entries)
            if clash:
                raise ValueError(f"entries {sorted(clash)} are both free and set by the design map")
            entries.update(mapped)
        self.set_entries = tuple(entries)
        slots = {}
        for name, expr in entries.items():
            i, v = p_slot(name, expr, mdl.layout)
            slots[i] = v
        p = ca.vertcat(*[slots.get(i, self.p_par[i]) for i in range(mdl.layout.size)])
        self.p = p
        nz = 4 if formulation == "symmetric" else 3
        z0 = ca.MX.sym("z0", nz)
        s0 = _touchdown(formulation, z0)
        self.touchdown = s0
        stances, parts, shoot, forces = [], [z0], [], []
        self.calls = []  # the interval maps (MappedCall), for assembled derivatives
        u_parts = []
        sigma, s_start = 1.0, s0
        for k, grid in enumerate(self.grids):
            nodes = ca.MX.sym(f"nodes{k}", 6, grid.n_intervals)
            T = ca.MX.sym(f"T{k}")
            u = {c.name: ca.MX.sym(f"u_{c.name}_{k}", c.size, grid.n_intervals + 1)
                 for c in self.controls}
            if self.controls:
                res, F = shoot_controlled(mdl, grid, s_start, nodes, T, sigma, p,
                                           self.controls, hook, u)
            else:
                res, F = shoot_stance(mdl, grid, s_start, nodes, T, sigma, p, self.calls)
            stances.append(Stance(s_start, nodes, T, F, sigma, grid, u))
            parts += [ca.vec(nodes), T]
            u_parts.append(u)
            shoot.append(res)
            forces.append(ca.vec(F))
            s_start, sigma = nodes[:, -1], -sigma
        self._stances = tuple(stances)
        for c in self.controls:
            parts += [ca.vec(u[c.name]) for u in u_parts]
        own = list(parts)
        parts.append(q)
        if not self.shared:
            own.append(q)
        period = periodicity(formulation, s0, stances[-1].nodes[:, -1])
        self.w = ca.vertcat(*parts)
        self.w_own = ca.vertcat(*own)
        self.sym = dict(s0=s0, stances=[st.as_dict() for st in stances], p=p, q=q,
                        period=period, p_par=self.p_par)
        self.period = period
        g = [*shoot, period, *forces]
        self._n_eq = sum(x.shape[0] for x in shoot) + period.shape[0]
        self._force_sizes = [x.shape[0] for x in forces]
        off = self._n_eq + sum(self._force_sizes)
        self.constraint_index, self._g_bounds = {}, {}
        # The stride frequency moves with the design: bound each stance's phase T Omega / pi
        # (stay on its side of the kink) instead of T itself.
        self.omega_free = bool(ca.depends_on(self.mdl.omega(p), q)) if q.numel() else False
        terms = list(self.constraints)
        if self.omega_free:
            phase = ca.vertcat(*[st.T * self.mdl.omega(p) / math.pi for st in stances])
            lo = [1.0 if grid.kink else 0.2 for grid in self.grids]
            hi = [2.0 if grid.kink else 1.0 for grid in self.grids]
            terms.insert(0, Constraint("phase", phase, lo, hi))
        for term in terms:
            if term.name in self.constraint_index:
                raise ValueError(f"constraint {term.name!r} given twice")
            expr = ca.vec(build_term(term.expr, self))
            n = expr.shape[0]
            g.append(expr)
            self.constraint_index[term.name] = slice(off, off + n)
            self._g_bounds[term.name] = (np.broadcast_to(np.asarray(term.lower, float), (n,)).copy(),
                                         np.broadcast_to(np.asarray(term.upper, float), (n,)).copy())
            off += n
        self.g = ca.vertcat(*g)
        f = ca.MX(0)
        for i, term in enumerate(self.objectives):
            e = build_term(term.expr, self)
            e = e if term.weight == 1.0 else term.weight * e
            f = e if i == 0 else f + e
        self.f = f
        self.square = not names and not self.controls and not self.objectives \
            and not self.constraints
        self.newton = bool(newton) and self.square
        self._opts = _ipopt_options(GAIT_IPOPT, ipopt, hessian)
        self._solver = self._uncompiled_solver = None
        self.compiled, self._compile_tried, self._nlp_key = False, False, None
        #: whether this NLP's library is awaited from a detached build (see _maybe_compile)
        self._awaiting_build = False
        #: Ipopt's wall time on this NLP so far [s], in this process
        self.ipopt_seconds = 0.0
        #: Ipopt's uncompiled wall time on this NLP over every run [s] (the lazy-compile
        #: counter: the cache's tally, read before the first Ipopt solve and added to at
        #: each uncompiled solve)
        self.tally_seconds = 0.0
        self._tally_read = False
        #: time.monotonic() before which a refused detached build is not asked for again
        self._retry_build_at = 0.0
        self._layout()
        clash = set(self.constraint_index) & set(self.index)
        if clash:
            raise ValueError(f"names {sorted(clash)} are both constraints and variables")
        self._output_builders = dict(outputs or {})
        self.output_exprs = {name: build_term(e, self) for name, e in self._output_builders.items()}
        self._outputs = Outputs("gait_outputs", [self.w, self.p_par], self.output_exprs)
        self._p_fn = None

    # -- symbolic accessors ---------------------------------------------------------------
    def stance(self, k: int) -> Stance:
        """Symbolic pieces of stance ``k`` (0 left, 1 right)."""
        return self._stances[k]

    @property
    def durations(self) -> list:
        """Stance durations T_k [s] (MX)."""
        return [st.T for st in self._stances]

    def forces(self, k: int):
        """Axial leg forces [N] of stance ``k`` at every RK4 step end, MX (3, steps)."""
        return self._stances[k].F

    def variable(self, name: str):
        """The design variable ``name`` (MX scalar)."""
        return self._vars[name]

    def control(self, name: str, k: int = 0):
        """Values of control ``name`` at the nodes of stance ``k``, MX (size, n + 1)."""
        return self._stances[k].u[name]

    def entry(self, name: str):
        """Entry ``name`` of the parameter vector the dynamics see, in the layout's unit."""
        return p_read(self.p, name, self.mdl.layout)

    @property
    def omega(self):
        """Stride angular frequency Omega [rad/s] the dynamics see (MX)."""
        return self.mdl.omega(self.p)

    # -- derived problems -----------------------------------------------------------------
    def extended(self, objectives=(), constraints=(), outputs=None) -> "GaitNLP":
        """A new NLP with these terms added (this one is unchanged)."""
        if self.shared:
            raise ValueError("extend a block of a stack through the stack")
        return GaitNLP(self.mdl, self.formulation, self.grids, self.free, self.design, None,
                       self.controls, self.hook, self.objectives + tuple(objectives),
                       self.constraints + tuple(constraints),
                       {**self._output_builders, **(outputs or {})}, self._ipopt,
                       self._hessian, self._newton)

    # -- layout ---------------------------------------------------------------------------
    def _layout(self):
        nz = 4 if self.formulation == "symmetric" else 3
        idx, off = {"z0": slice(0, nz)}, nz
        for k, grid in enumerate(self.grids):
            n = 6 * grid.n_intervals
            idx[f"nodes{k}"] = slice(off, off + n)
            idx[f"T{k}"] = off + n
            off += n + 1
        for c in self.controls:
            sl = []
            for k, grid in enumerate(self.grids):
                n = c.size * (grid.n_intervals + 1)
                idx[f"u_{c.name}_{k}"] = slice(off, off + n)
                sl.append(np.arange(off, off + n))
                off += n
            idx[c.name] = np.concatenate(sl)
        idx["q"] = slice(off, off + len(self.variable_names))
        for i, n in enumerate(self.variable_names):
            idx[n] = off + i
        self.index = idx

    def unpack(self, w):
        """Split a decision vector into ``s0`` (6,), per-stance ``(nodes (6, n), T)`` and q."""
        w = np.asarray(w, float).ravel()
        z0 = w[self.index["z0"]]
        s0 = np.r_[0.0, 0.0, z0] if self.formulation == "symmetric" else np.r_[0.0, 0.0, 0.0, z0]
        stances = []
        for k, grid in enumerate(self.grids):
            nodes = w[self.index[f"nodes{k}"]].reshape(grid.n_intervals, 6).T
            stances.append((nodes, float(w[self.index[f"T{k}"]])))
        return s0, stances, w[self.index["q"]]

    def controls_of(self, w) -> dict:
        """Control values of a decision vector: ``{name: [array (size, n + 1) per stance]}``."""
        w = np.asarray(w, float).ravel()
        return {c.name: [w[self.index[f"u_{c.name}_{k}"]].reshape(grid.n_intervals + 1, c.size).T
                         for k, grid in enumerate(self.grids)] for c in self.controls}

    def pack(self, s0, stances, q=(), u=None):
        """Inverse of :meth:`unpack` (nodes resampled by the caller to the right size).

        ``u`` maps control names to per-stance arrays (size, n + 1); missing controls are
        zero.  With a shared design symbol ``q`` is still appended (as in ``w``).
        """
        z0 = s0[2:] if self.formulation == "symmetric" else s0[3:]
        parts = [np.asarray(z0, float)]
        for nodes, T in stances:
            parts += [np.asarray(nodes, float).T.ravel(), [T]]
        for c in self.controls:
            for k, grid in enumerate(self.grids):
                vals = (u or {}).get(c.name)
                parts.append(np.zeros(c.size * (grid.n_intervals + 1)) if vals is None
                             else np.asarray(vals[k], float).T.ravel())
        parts.append(np.asarray(q, float))
        return np.concatenate(parts)

    def p_value(self, p, q):
        """The numeric parameter vector the dynamics see at NLP parameter ``p`` and design
        variables ``q``."""
        if not self.variable_names:
            return np.asarray(p, float)
        if self._p_fn is None:
            self._p_fn = ca.Function("p_of_q", [self.q, self.p_par], [self.p])
        return np.asarray(self._p_fn(q, p), float).ravel()

    def bounds(self, omega, lift, q_bounds=None, bounds=None):
        """Variable and constraint bounds.

        Parameters
        ----------
        omega : float
            Stride angular frequency [rad/s]; fixes where the kink node must lie (unless
            the frequency is a design variable: then the phase constraint does).
        lift : sequence of int
            Index 0-2 of the lifting leg within each stance's tripod.
        q_bounds : (lower, upper) arrays for the design variables, or None.
        bounds : dict or None
            ``{name: (lower, upper)}`` replacing the bounds of named constraints, design
            variables, controls or any name of :attr:`index`, for this call only.

        Returns
        -------
        lbx, ubx, lbg, ubg : ndarray
            Fresh arrays (the NLP keeps no state of a call).
        """
        n = self.w.shape[0]
        lbx, ubx = np.full(n, -INF), np.full(n, INF)
        half = math.pi / omega
        for k, grid in enumerate(self.grids):
            i = self.index[f"T{k}"]
            if self.omega_free:
                lbx[i], ubx[i] = 1e-4, INF
            else:
                lbx[i], ubx[i] = (half, 2 * half) if grid.kink else (0.2 * half, half)
        for c in self.controls:
            lbx[self.index[c.name]], ubx[self.index[c.name]] = c.lower, c.upper
        if q_bounds is not None:
            lbx[self.index["q"]], ubx[self.index["q"]] = q_bounds
        lbg = [np.zeros(self._n_eq)]
        ubg = [np.zeros(self._n_eq)]
        for size, j in zip(self._force_sizes, lift):
            lo, hi = np.zeros(size), np.full(size, INF)
            hi[size - 3 + j] = 0.0  # guard F_j(T) = 0 at liftoff
            lbg.append(lo)
            ubg.append(hi)
        for name in self.constraint_index:
            lo, hi = self._g_bounds[name]
            lbg.append(lo.copy())
            ubg.append(hi.copy())
        lbg, ubg = np.concatenate(lbg), np.concatenate(ubg)
        for name, (lo, hi) in (bounds or {}).items():
            if name in self.constraint_index:
                sl = self.constraint_index[name]
                lbg[sl], ubg[sl] = lo, hi
            elif name in self.index:
                lbx[self.index[name]], ubx[self.index[name]] = lo, hi
            else:
                raise KeyError(f"no constraint or variable named {name!r}")
        return lbx, ubx, lbg, ubg

    # -- solving --------------------------------------------------------------------------
    @property
    def solver(self):
        """The Ipopt nlpsol (built at first use)."""
        if self._solver is None:
            self._solver = self._uncompiled
        return self._solver

    @solver.setter
    def solver(self, value):
        self._solver = value

    @property
    def _uncompiled(self):
        if self._uncompiled_solver is None:
            self._uncompiled_solver = ca.nlpsol(
                "gait", "ipopt", {"x": self._decision(), "p": self.p_par, "f": self.f,
                                  "g": self.g}, self._opts)
        return self._uncompiled_solver

    def _decision(self):
        if self.shared:
            raise ValueError("a block with a shared design symbol is solved inside its GaitStack")
        return self.w

    def _omega_of(self, p, w0):
        if not self.variable_names:
            return float(self.mdl.omega(np.asarray(p, float)))
        q = np.asarray(w0, float)[self.index["q"]]
        return float(self.mdl.omega(self.p_value(p, q)))

    def evaluate(self, w, p) -> dict:
        """The registered outputs at decision vector ``w`` and NLP parameter ``p``."""
        return self._outputs(np.asarray(w, float), np.asarray(p, float))

    def constraint_values(self, g) -> dict:
        """Values of the named constraints in a constraint vector ``g``."""
        g = np.asarray(g, float).ravel()
        return {name: g[sl] for name, sl in self.constraint_index.items()}

    def solve(self, p, lift, w0, lam_g0=None, lam_x0=None, q_bounds=None, bounds=None,
              objectives=(), constraints=()):
        """Solve for a periodic gait at parameter vector ``p`` from guess ``w0``.

        Parameters
        ----------
        p : array
            The NLP parameter (the model's parameter vector).
        lift : sequence of int
            Lifting leg (0-2 within the tripod) of each stance.
        w0 : array
            Initial guess (layout in the module docstring).
        lam_g0, lam_x0 : array, optional
            Multipliers for a warm start.
        q_bounds : (lower, upper), optional
            Bounds of the design variables.
        bounds : dict, optional
            ``{name: (lower, upper)}`` for named constraints or variables, this solve only.
        objectives, constraints : sequences of terms, optional
            Added for this solve only: the solve runs on :meth:`extended` (a new NLP).

        Returns
        -------
        NLPResult
            With ``outputs`` (the registered outputs) and ``constraints`` (named values).
        """
        if objectives or constraints:
            return self.extended(objectives, constraints).solve(p, lift, w0, lam_g0, lam_x0,
                                                               q_bounds, bounds)
        omega = self._omega_of(p, w0)
        lbx, ubx, lbg, ubg = self.bounds(omega, lift, q_bounds, bounds)
        w0 = np.clip(np.asarray(w0, float), lbx, ubx)
        if self.newton:
            res = self._solve_newton(p, lift, w0, lbx, ubx)
            if res is not None:
                return self._finish(res, p)
        self._maybe_compile()
        args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if lam_g0 is not None:
            args.update(lam_g0=lam_g0, lam_x0=lam_x0)
        solver = self.solver
        t = time.perf_counter()
        with interruptible():  # Ctrl-C stops Ipopt and the run, not just this solve
            sol = solver(**args)
        elapsed = time.perf_counter() - t
        st = solver.stats()
        self.ipopt_seconds += elapsed
        if not self.compiled and self._nlp_key is not None and not self._compile_tried:
            self.tally_seconds = compiled.add_uncompiled_time("gait_nlp", self._nlp_key, elapsed)
        return self._finish(NLPResult(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                                      np.asarray(sol["lam_x"]).ravel(), bool(st["success"]),
                                      st["return_status"], int(st.get("iter_count", -1)), elapsed,
                                      float(sol["f"]), np.asarray(sol["g"]).ravel()), p)

    def _finish(self, res, p):
        if self.output_exprs:
            res.outputs = self.evaluate(res.w, p)
        if self.constraint_index:
            res.constraints = self.constraint_values(res.g)
        return res

    # -- compiled NLP functions ------------------------------------------------------------
    def _functions(self):
        """The oracle ``nlp`` and its derivative functions, as nlpsol loads them from C."""
        return compiled.nlp_functions(self._uncompiled)

    def _key(self) -> str:
        """The cache key of the NLP's library: its recipe for the plain gait NLP of the
        paper's model (:meth:`Model.recipe <hexopt.model.dynamics.Model.recipe>`: nothing
        is built to name it, where Ipopt's derivative functions take 0.1-0.3 s to build
        and serialize), else the serialization of those functions."""
        if self._nlp_key is None:
            plain = self.square and self.design is None and not self.shared
            recipe = recipe_of(self.mdl, self.formulation, repr(self.grids),
                               repr(self._hessian)) if plain else None
            self._nlp_key = (compiled.recipe_key("gait_nlp", *recipe, flags=GAIT_NLP_FLAGS,
                                                  builder=__name__)
                             if recipe is not None
                             else compiled.function_key(self._functions(), GAIT_NLP_FLAGS))
        return self._nlp_key

    def compile(self) -> bool:
        """Let Ipopt use C code of the NLP's functions (compiled once, then cached).

        Returns whether compiled code is in use; without a compiler nothing changes.
        """
        self._compile_tried = True
        if not self.compiled and compiled.enabled():
            key = self._key()
            sol = compiled.cached_nlp("gait_nlp", key, self._opts, solver_name="gait") or \
                compiled.compile_nlp(self._functions(), "gait_nlp", key, self._opts,
                                     GAIT_NLP_FLAGS, solver_name="gait")
            if sol is not None:
                self.solver, self.compiled = sol, True
        return self.compiled

    def _maybe_compile(self):
        """The lazy-compile policy of :mod:`hexopt.compiled`, for Ipopt's functions.

        The NLP's library is loaded if cached; else compiled before the first Ipopt solve
        (``eager``) or, under ``auto``, once Ipopt has spent :data:`IPOPT_COMPILE_AFTER_S`
        on this NLP uncompiled, in this run and earlier ones (their tally is read before
        the first Ipopt solve, so an NLP that a process solves once still asks): then a
        detached, low-priority process compiles it
        (:func:`hexopt.compiled.start_nlp_build`; gcc takes 30-60 s for
        a full-stride NLP, which the run would otherwise wait for) and the solves go on
        uncompiled until the library is there, from the first solve after that (a file
        check per solve).  While another build holds the slot
        (:attr:`~hexopt.compiled.BuildRequest.SLOT_BUSY`), the NLP asks again every
        :data:`BUILD_RETRY_S`.  The library does the oracle's operations in their order,
        so the iterates are the same either way.
        """
        if self.compiled or not compiled.enabled():
            return
        if self._nlp_key is None:
            if compiled.is_cached("gait_nlp", self._key()):
                self.compile()
                return
        if self._awaiting_build:
            if compiled.is_cached("gait_nlp", self._nlp_key):
                self._awaiting_build = False
                self.compile()  # loads the detached build's library
            return
        if self._compile_tried:
            return
        if compiled.mode() == "eager":
            self.compile()
            return
        if not self._tally_read:
            # the earlier runs' tally counts from this process's first solve: an NLP that
            # each process solves once would otherwise never ask
            self._tally_read = True
            self.tally_seconds = compiled.uncompiled_time("gait_nlp", self._nlp_key)
        if self.tally_seconds >= IPOPT_COMPILE_AFTER_S and \
                time.monotonic() >= self._retry_build_at:
            outcome = compiled.start_nlp_build(self._uncompiled.oracle(), self._opts,
                                               "gait_nlp", self._nlp_key, GAIT_NLP_FLAGS)
            if outcome is compiled.BuildRequest.SLOT_BUSY:  # ask again later in this run
                self._retry_build_at = time.monotonic() + BUILD_RETRY_S
            else:
                # Started here, under way elsewhere or cached: the library appears in the
                # cache (a failed build leaves none, and the solves stay as they are).
                # Compilation off, or no process could start: nothing to wait for.
                self._compile_tried, self._awaiting_build = True, outcome.coming

    # -- Newton on the condensed equations --------------------------------------------------
    def _z_index(self):
        idx = list(range(self.index["z0"].stop))
        return np.array(idx + [self.index[f"T{k}"] for k in range(len(self.grids))])

    def _solve_newton(self, p, lift, w0, lbx, ubx, max_iter=30, xtol=1e-12):
        """Root of the condensed equations from ``w0``, or None if it is not the NLP's.

        Damped Newton (:func:`hexopt.numerics.newton.newton`): backtracking on the scaled
        residual norm, iterates projected into the (slightly shrunk) bounds of the
        durations, so a guess on a bound (a neighbour's duration clipped to this
        frequency's pi/Omega) is no obstacle.  Converged when the Newton correction is below
        ``xtol`` relative to each unknown, i.e. the error of the returned point is below it.
        """
        t0 = time.perf_counter()
        fn = newton_function(self.mdl, self.formulation, self.grids)
        iz = self._z_index()
        lo, hi = lbx[iz], ubx[iz]
        margin = np.where(np.isfinite(hi - lo), 1e-6 * (hi - lo), 0.0)
        lo_in, hi_in = lo + margin, hi - margin
        z = np.clip(w0[iz], lo_in, hi_in)
        ns = len(self.grids)
        e = np.zeros(3 * ns)
        for k, j in enumerate(lift):
            e[3 * k + int(j)] = 1.0
        f_scale = max(float(np.max(np.abs(np.asarray(p)[self.mdl.layout.slice("amplitudes")]))), 1e-30)
        row_scale = np.ones(len(z))
        row_scale[len(z) - ns:] = 1.0 / f_scale  # guards in N, periodicity in m/s, rad/s
        pz = ca.DM(np.asarray(p, float))
        ez = ca.DM(e)

        def evaluate(zz):
            out = fn.call([ca.DM(zz), pz, ez])
            return np.asarray(out[0]).ravel(), np.asarray(out[1]), out

        sol = newton(evaluate, z, tol=xtol, max_iter=max_iter, relative=True,
                     damping=Damping(merit_scale=row_scale), bounds=(lo_in, hi_in))
        if not sol.converged:
            return None
        z, r, out, it = sol.z, sol.residual, sol.aux, sol.iterations
        nodes, F = np.asarray(out[2]), np.asarray(out[3])
        # Accept only the NLP's own solution: every non-guard force >= 0, durations in bounds.
        guard = np.zeros(F.shape, bool)
        col, ncol, stances = 0, 0, []
        for k, grid in enumerate(self.grids):
            steps = grid.n_intervals * grid.substeps
            guard[int(lift[k]), ncol + steps - 1] = True
            stances.append((nodes[:, col:col + grid.n_intervals], float(z[len(z) - ns + k])))
            col, ncol = col + grid.n_intervals, ncol + steps
        if np.any(F[~guard] < 0.0) or np.any(z < lo) or np.any(z > hi):
            return None
        nz = len(z) - ns
        s0 = np.r_[np.zeros(6 - nz), z[:nz]]
        w = self.pack(s0, stances)
        widths = [grid.n_intervals * grid.substeps for grid in self.grids]
        offs = np.cumsum([0] + widths)
        g = np.concatenate([np.zeros(self._n_eq - len(r) + ns), r[:len(r) - ns]]
                           + [F[:, offs[k]:offs[k + 1]].T.ravel() for k in range(ns)])
        return NLPResult(w, np.zeros(self.g.shape[0]), np.zeros(self.w.shape[0]), True,
                         "Solve_Succeeded", it, time.perf_counter() - t0, 0.0, g, "newton")
