"""Several gait NLPs in one Ipopt problem, sharing design variables.

A :class:`GaitStack` is built from :class:`~hexopt.transcription.periodic.GaitNLP` blocks
through their public symbols (``w_own``, ``g``, ``p_par``, ``bounds``, outputs), never by
substituting into their graphs; the blocks' own nlpsols are never built.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexopt import compiled
from hexopt.interrupt import interruptible
from hexopt.transcription.derivatives import FLAGS, AssembledDerivatives
from hexopt.transcription.periodic import GaitNLP, NLPResult
from hexopt.transcription.terms import INF, Outputs

log = logging.getLogger(__name__)


#: Seconds of one uncompiled Ipopt solve after which the stack's NLP is compiled in the
#: background for later runs (a 5-speed design stack: 4 s uncompiled, 0.8 s compiled).
COMPILE_AFTER_S = 2.0


@dataclass(frozen=True)
class StackBlock:
    """One gait NLP inside a :class:`GaitStack`, with what the stack adds to it.

    Attributes
    ----------
    nlp : GaitNLP
        Usually built with ``design_symbol`` (the stack's shared design variables); its
        own nlpsol is never built.
    p : array
        Its NLP parameter value.
    lift : tuple of int
        Lifting leg of each stance (0-2 within the tripod).
    omega : float
        Stride angular frequency [rad/s] for the duration bounds (when it is fixed).
    variables : tuple of Variable
        Placed right after the block's own gait variables in the stack's ``x``.
    constraints : tuple of Constraint
        MX expressions (of anything in the stack's ``x``), right after the block's ``g``.
    outputs : dict
        ``{name: MX}`` evaluated on the stack's solutions as ``"name[k]"``.
    bounds : dict or None
        Replacements of the block's own bounds by name (see :meth:`GaitNLP.bounds`).
    """

    nlp: GaitNLP
    p: object
    lift: tuple
    omega: float
    variables: tuple = ()
    constraints: tuple = ()
    outputs: dict = field(default_factory=dict)
    bounds: dict | None = None


class GaitStack:
    """Several gait NLPs in one Ipopt problem, sharing design variables.

    Decision vector, in order::

        x = [w_own(block 0), variables(block 0), ..., w_own(block K-1), variables(block K-1),
             variables (the stack's, e.g. the shared design symbol, epigraph variables)]

    Constraints: for each block its ``g`` then its extra constraints; then the stack's.
    The NLP parameter is the blocks' ``p_par`` stacked (values ``StackBlock.p``).  Every
    symbol an expression uses must be in ``x`` or a block's ``p_par``.

    Parameters
    ----------
    blocks : sequence of StackBlock
    variables : sequence of Variable
    objectives, constraints : sequences of Objective, Constraint (MX expressions)
    outputs : dict
        ``{name: MX}`` of the stack's ``x`` and parameter.
    options : dict
        nlpsol options (``ipopt.*``), complete.
    calls : sequence of MappedCall
        The mapped calls of the blocks' graphs (``GaitNLP.calls``, ...): when given, the
        Lagrangian Hessian and the constraint Jacobian are assembled interval by interval
        (:mod:`~hexopt.transcription.derivatives`) instead of by CasADi on the whole graph:
        the same matrices, ~2 s instead of ~20 s to build.

    Scaling
    -------
    :meth:`scale_variables` (before the first solve) makes Ipopt work on x / D instead of
    x, D > 0 a typical magnitude of each variable.  Ipopt scales no variables itself; in
    SI units the stack's variables span 1e-4 m (spline coefficients) to 1e2 (some
    sensitivities), and its steps are then badly sized.  Inputs and results of
    :meth:`solve` stay in x.
    """

    def __init__(self, blocks, variables=(), objectives=(), constraints=(), outputs=None,
                 options=None, calls=()):
        self.blocks = tuple(blocks)
        self.variables = tuple(variables)
        self.objectives, self.constraints = tuple(objectives), tuple(constraints)
        x, g, self.block_index, self.index = [], [], [], {}
        self.constraint_index, self._g_bounds = {}, {}
        off, goff = 0, 0
        for k, blk in enumerate(self.blocks):
            n = blk.nlp.w_own.shape[0]
            x.append(blk.nlp.w_own)
            bidx = {"w": slice(off, off + n)}
            off += n
            for v in blk.variables:
                m = v.symbol.numel()
                x.append(ca.vec(v.symbol))
                bidx[v.name] = slice(off, off + m)
                off += m
            self.block_index.append(bidx)
            m = blk.nlp.g.shape[0]
            g.append(blk.nlp.g)
            self.constraint_index[(k, "gait")] = slice(goff, goff + m)
            goff += m
            for c in blk.constraints:
                goff = self._add_constraint(g, (k, c.name), c, goff)
        for v in self.variables:
            m = v.symbol.numel()
            x.append(ca.vec(v.symbol))
            self.index[v.name] = slice(off, off + m)
            off += m
        for c in self.constraints:
            goff = self._add_constraint(g, c.name, c, goff)
        self.x, self.g = ca.vertcat(*x), ca.vertcat(*g)
        self.p = ca.vertcat(*[blk.nlp.p_par for blk in self.blocks])
        self.p_value = np.concatenate([np.asarray(blk.p, float) for blk in self.blocks])
        f = ca.MX(0)
        for i, term in enumerate(self.objectives):
            e = term.expr if term.weight == 1.0 else term.weight * term.expr
            f = e if i == 0 else f + e
        self.f = f
        exprs = {}
        for k, blk in enumerate(self.blocks):
            exprs.update({f"{name}[{k}]": e for name, e in blk.outputs.items()})
            exprs.update({f"{name}[{k}]": e for name, e in blk.nlp.output_exprs.items()})
        exprs.update(outputs or {})
        self._outputs = Outputs("stack_outputs", [self.x, self.p], exprs)
        self._opts = dict(options or {})
        self._solver = None
        self._scale = None
        self.calls = tuple(calls)
        self.derivatives_build_s = 0.0
        #: Whether Ipopt evaluates compiled code (a cached library of this NLP, or, for
        #: an NLP with ``calls``, of every per-interval derivative function)
        self.compiled = False
        self._nlp_key, self._build_asked = None, False
        # the derivative pieces (with calls), the jobs started for them, whether the
        # solver was rebuilt on their libraries
        self._pieces, self._jobs, self._switched = None, 0, False

    def scale_variables(self, x_typical, floor: float):
        """Solve in x / D with D_i = max(|x_typical_i|, floor); a variable whose typical
        value is 0 uses its largest finite bound magnitude (at most 1) instead, if that is
        larger.  Must come before the solver is built."""
        if self._solver is not None:
            raise RuntimeError("scale_variables after the solver was built")
        x = np.abs(np.asarray(x_typical, float))
        lbx, ubx, _, _ = self.bounds()
        fin = lambda b: np.where(np.isfinite(b), np.abs(b), 0.0)
        bound = np.where(x == 0, np.minimum(np.maximum(fin(lbx), fin(ubx)), 1.0), 0.0)
        self._scale = np.maximum.reduce([x, bound, np.full_like(x, float(floor))])

    def _add_constraint(self, g, key, c, goff):
        if key in self.constraint_index:
            raise ValueError(f"constraint {key!r} given twice")
        e = ca.vec(c.expr)
        n = e.shape[0]
        g.append(e)
        self.constraint_index[key] = slice(goff, goff + n)
        self._g_bounds[key] = (np.broadcast_to(np.asarray(c.lower, float), (n,)).copy(),
                               np.broadcast_to(np.asarray(c.upper, float), (n,)).copy())
        return goff + n

    @property
    def solver(self):
        """The Ipopt nlpsol of the stack (built at first use)."""
        if self._solver is None:
            x, f, g, opts = self.x, self.f, self.g, dict(self._opts)
            D = None if self._scale is None else ca.DM(self._scale)
            if D is not None:  # Ipopt works on x_s = x / D
                x = ca.MX.sym("x_scaled", self.x.shape[0])
                f, g = ca.Function("fg", [self.x, self.p], [self.f, self.g])(D * x, self.p)
            if self.calls:
                opts.update(self._assembled_derivatives(x, D))
                self._solver = ca.nlpsol("stack", "ipopt",
                                         {"x": x, "p": self.p, "f": f, "g": g}, opts)
                return self._solver
            # CasADi's own derivatives: compiled once (in the background) and cached; the
            # library does the VM's operations in its order (the same iterates).
            self._oracle = ca.Function("nlp", [x, self.p], [f, g], ["x", "p"], ["f", "g"])
            self._oracle_opts = opts
            self._nlp_key = compiled.nlp_key(self._oracle, opts) if compiled.enabled() else None
            lib = compiled.cached_nlp("stack_nlp", self._nlp_key, opts) if self._nlp_key else None
            if lib is None and self._nlp_key and compiled.mode() == "eager":
                lib = self._compile_now()
            self.compiled = lib is not None
            self._solver = lib if lib is not None else ca.nlpsol("stack", "ipopt", self._oracle,
                                                                  opts)
        return self._solver

    def _compile_now(self):
        """Generate, compile and load the NLP library here (policy ``eager``)."""
        sol = ca.nlpsol("stack", "ipopt", self._oracle, self._oracle_opts)
        return compiled.compile_nlp(compiled.nlp_functions(sol), "stack_nlp", self._nlp_key,
                                    self._oracle_opts)

    def _after_solve(self, elapsed: float, hessians: int):
        """The lazy-compile policy for the stack's Ipopt functions: an NLP whose solve took
        :data:`COMPILE_AFTER_S` or more uncompiled is compiled in a detached process for
        the next run (policy ``auto``).  With ``calls``, that is its per-interval
        derivative functions, and once all of them are in the cache the next solve
        rebuilds the nlpsol on them (the same numbers); the solve's ``hessians``
        evaluations count towards the deferred pieces' own threshold
        (:meth:`~hexopt.transcription.derivatives.Pieces.tally_deferred`)."""
        if compiled.mode() != "auto" or not compiled.enabled():
            return
        if self._pieces is not None and self._pieces.deferred:
            self._pieces.tally_deferred(hessians)
        if self.compiled:
            return
        if self._pieces is not None:
            if self._pieces.all_cached():
                if not self._switched:  # once: a library that cannot load stays uncompiled
                    self._switched, self._solver = True, None
            elif elapsed >= COMPILE_AFTER_S and self._jobs < compiled.MAX_BACKGROUND_BUILDS:
                # a later solve may start a second job beside the first (they share the
                # pieces); a bounded number, should gcc fail on one
                self._jobs += compiled.start_function_builds(self._pieces.uncompiled, FLAGS)
            return
        if self._nlp_key is None or self._build_asked:
            return
        if elapsed >= COMPILE_AFTER_S:  # a busy slot: ask again at the next slow solve
            self._build_asked = compiled.start_nlp_build(
                self._oracle, self._oracle_opts, "stack_nlp",
                self._nlp_key) is not compiled.BuildRequest.SLOT_BUSY

    def _assembled_derivatives(self, xs, D) -> dict:
        """nlpsol's ``hess_lag`` and ``jac_g`` from :mod:`~hexopt.transcription.derivatives`,
        in the solver's variables ``xs`` (x / D, or x itself when D is None)."""
        t = time.perf_counter()
        derivatives = AssembledDerivatives(self.x, self.p, self.calls)
        hess, jac = derivatives.hessian(self.f, self.g), derivatives.jacobian(self.g)
        self._pieces = derivatives.pieces
        self.compiled = not self._pieces.uncompiled
        self.derivatives_build_s = time.perf_counter() - t
        if D is None:
            return {"hess_lag": hess, "jac_g": jac}
        # d/dx_s = d/dx diag(D), d2/dx_s2 = diag(D) d2/dx2 diag(D) (still upper triangular)
        lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.g.shape[0])
        H = ca.mtimes([ca.diag(D), hess(D * xs, self.p, lf, lg), ca.diag(D)])
        g_val, J = jac(D * xs, self.p)
        return {"hess_lag": ca.Function("hess_lag", [xs, self.p, lf, lg], [H],
                                        ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
                "jac_g": ca.Function("jac_g", [xs, self.p], [g_val, ca.mtimes(J, ca.diag(D))],
                                     ["x", "p"], ["g", "jac_g_x"])}

    def bounds(self, bounds=None):
        """``(lbx, ubx, lbg, ubg)``, fresh arrays; ``bounds`` = ``{name: (lo, hi)}`` replaces
        the stack's named variables and constraints (``(k, name)`` for block k's: its
        extra variables and constraints, or any name of its GaitNLP's ``index``)."""
        nx, ng = self.x.shape[0], self.g.shape[0]
        lbx, ubx = np.full(nx, -INF), np.full(nx, INF)
        lbg, ubg = np.zeros(ng), np.zeros(ng)
        for k, blk in enumerate(self.blocks):
            lx, ux, lg, ug = blk.nlp.bounds(blk.omega, blk.lift, None, blk.bounds)
            own = self.block_index[k]["w"]
            n = own.stop - own.start
            lbx[own], ubx[own] = lx[:n], ux[:n]
            for v in blk.variables:
                sl = self.block_index[k][v.name]
                lbx[sl], ubx[sl] = v.lower, v.upper
            sl = self.constraint_index[(k, "gait")]
            lbg[sl], ubg[sl] = lg, ug
        for v in self.variables:
            lbx[self.index[v.name]], ubx[self.index[v.name]] = v.lower, v.upper
        for key, (lo, hi) in self._g_bounds.items():
            lbg[self.constraint_index[key]], ubg[self.constraint_index[key]] = lo, hi
        for key, (lo, hi) in (bounds or {}).items():
            if key in self.constraint_index:
                lbg[self.constraint_index[key]], ubg[self.constraint_index[key]] = lo, hi
            elif key in self.index:
                lbx[self.index[key]], ubx[self.index[key]] = lo, hi
            elif isinstance(key, tuple) and key[1] in self.block_index[key[0]]:
                sl = self.block_index[key[0]][key[1]]
                lbx[sl], ubx[sl] = lo, hi
            elif isinstance(key, tuple) and key[1] in self.blocks[key[0]].nlp.index:
                # a block's own variable by its GaitNLP name (e.g. a free entry of p)
                own = self.block_index[key[0]]["w"]
                pos = np.arange(own.start, own.stop)[self.blocks[key[0]].nlp.index[key[1]]]
                lbx[pos], ubx[pos] = lo, hi
            else:
                raise KeyError(f"no constraint or variable named {key!r}")
        return lbx, ubx, lbg, ubg

    def evaluate(self, x, p=None) -> dict:
        """The registered outputs at ``x`` (block outputs as ``"name[k]"``)."""
        return self._outputs(np.asarray(x, float), self.p_value if p is None else np.asarray(p, float))

    def block_w(self, x, k):
        """Block k's own gait variables in a stack decision vector."""
        return np.asarray(x, float)[self.block_index[k]["w"]]

    def solve(self, x0, bounds=None, p=None) -> NLPResult:
        """Run Ipopt from ``x0`` (clipped into the bounds); never changes the stack."""
        lbx, ubx, lbg, ubg = self.bounds(bounds)
        pv = self.p_value if p is None else np.asarray(p, float)
        solver = self.solver
        D = np.ones(lbx.size) if self._scale is None else self._scale
        log.debug("Ipopt starts: %d variables, %d constraints (%s)", lbx.size, lbg.size,
                  "compiled" if self.compiled else "uncompiled")
        t = time.perf_counter()
        with interruptible():  # Ctrl-C stops Ipopt and the run, not just this solve
            sol = solver(x0=np.clip(np.asarray(x0, float), lbx, ubx) / D, p=pv, lbx=lbx / D,
                         ubx=ubx / D, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - t
        st = solver.stats()
        self._after_solve(elapsed, int(st.get("n_call_nlp_hess_l", 0)))
        # back to x: x = D x_s; the bound multipliers of x are those of x_s over D
        res = NLPResult(np.asarray(sol["x"]).ravel() * D, np.asarray(sol["lam_g"]).ravel(),
                        np.asarray(sol["lam_x"]).ravel() / D, bool(st["success"]),
                        st["return_status"], int(st.get("iter_count", -1)), elapsed,
                        float(sol["f"]), np.asarray(sol["g"]).ravel())
        res.outputs = self.evaluate(res.w, pv)
        return res
