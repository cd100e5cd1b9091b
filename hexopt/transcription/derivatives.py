"""Exact first and second derivatives of an NLP, built interval by interval.

CasADi differentiates an expanded multiple-shooting NLP by sweeping the whole graph once
per colour, and every global variable (spline coefficients, feet) is a colour of its own:
for the optimal-control NLP at 20 intervals the Lagrangian Hessian is 18 M SX
instructions and ~15 s to build, the constraint Jacobian 4.9 M and ~4.5 s.  Here both
are assembled from pieces.  With Z = Phi(u(x)) the outputs of the mapped calls
(:class:`~hexopt.transcription.shooting.MappedCall`: the shooting intervals, the
sensitivity recursion),

    g(x) = G(x, Z),   L(x) = lam_f f(x, Z) + lam_g' G(x, Z).

When G and f are affine in Z and every call's inputs u are affine in x (both checked,
:class:`NotStructured` otherwise), the chain rule leaves

    dg/dx   = dG/dx |_Z  +  sum_k C_k J_k A_k,
    d2L/dx2 = d2L/dx2 |_Z  +  sum_k A_k' H_k A_k,

with C = dG/dZ (constant), A_k = du_k/dx (constant), J_k = dPhi/du (u_k) and
H_k = d2(mu_k' Phi)/du2 (u_k), mu_k = dL/dZ_k.  The first terms come from CasADi on the
graph without the calls (small); J_k and H_k from one per-interval function per call,
with respect to the inputs that vary, mapped over the intervals.  The results are the
same matrices as CasADi's up to rounding (``tests/test_derivatives.py``).  Measured at 20
intervals: Hessian 1.5 s to build instead of 15 s, 82 ms against 91 ms per evaluation.
Every per-interval function, and the Jacobian of the graph without the calls, is compiled
(:class:`Pieces`): loaded from its cached library, else evaluated by CasADi's virtual
machine while a detached process compiles it for the next solve
(:func:`~hexopt.compiled.start_function_builds`), with the same numbers either way; the
Hessian of that graph, whose build takes minutes and gigabytes, is compiled only once it
has cost :data:`DEFERRED_COMPILE_AFTER_S` uncompiled over the runs
(:meth:`Pieces.tally_deferred`).  Each map's intervals are shared among :data:`THREADS` threads.  The sensitivity
step's Hessian is 824 k instructions, 21 MB of C in one function, which gcc -O2 had not
compiled after 10 minutes and -O0 had taken 20 GB of memory on after 2; a Hessian that
large is built as blocks of its columns instead (:data:`SPLIT_INSTRUCTIONS`,
docs/design.md).
"""

from __future__ import annotations

import hashlib
import math
import time

import casadi as ca

from hexopt import compiled
from hexopt.cores import usable_cores

#: Threads over which the per-interval derivative functions are mapped (CasADi's
#: ``"thread"`` map).  Each interval is evaluated by one thread with the same operations,
#: so the numbers do not depend on the count.  Measured on ``oc_max_margin.yaml`` (two
#: cores, one BLAS thread): its Ipopt solve 2.37 s -> 1.77 s, the Hessian 88 -> 55 ms a call.
THREADS = min(4, usable_cores())


#: Compiler flags of the per-interval libraries: -O1, as fast as -O2 on them (a Hessian
#: block of 178 k instructions: 0.24 ms a call either way, against 1.08 ms in the virtual
#: machine) and compiled in 24 s instead of 39 s.
FLAGS = compiled.NLP_FLAGS

#: An interval Hessian estimated above this many instructions (those of its gradient
#: times the number of varying inputs, which overestimates by a third) is built as blocks
#: of its columns, each the Jacobian of the gradient with respect to some of the inputs,
#: of about :data:`BLOCK_INSTRUCTIONS` each: a block is ~4 MB of C that gcc -O1 compiles
#: in ~25 s and 1.3 GB.  The sensitivity step's 8 blocks have 0.98 M instructions in all
#: against the whole symmetric Hessian's 0.82 M, and their numbers differ from its in the
#: last bits, so the blocks are used compiled or not.
SPLIT_INSTRUCTIONS = 400_000
BLOCK_INSTRUCTIONS = 150_000

#: Seconds a deferred piece (:meth:`Pieces.function`: the Hessian of the graph without the
#: calls, ``hess_rest``) may cost uncompiled, summed over every run, before it is compiled:
#: building its SX function (which a cached library spares) and its calls in the virtual
#: machine.  Its build is dear: on ``oc_max_margin.yaml`` it is 498 k instructions,
#: 13 MB of C, and gcc -O1 took 4 min 56 s and 5.2 GB for a call of 0.62 ms instead of
#: 1.27 ms.  The gait NLPs are compiled after 10 s of uncompiled Ipopt for a build of
#: 30-60 s, a sixth to a third of its CPU; 60 s is a fifth of this one's.  A run of
#: ``oc_max_margin.yaml`` tallies 0.86 s (0.84 s of it building); the optimal-control study
#: of ``hexopt reproduce`` 22 s over five NLPs, 11 s for the largest (2026-12-24).
DEFERRED_COMPILE_AFTER_S = 60.0
#: Seconds of the virtual machine per SX instruction, to estimate a deferred piece's time
#: from its calls (Ipopt's count of Hessians): ``hess_rest`` of ``oc_max_margin.yaml``,
#: 1.27 ms for 498 k instructions, measured on 2026-12-24.
VM_SECONDS_PER_INSTRUCTION = 2.6e-9


class Pieces:
    """The derivative functions of one NLP (per interval, and the Jacobian and Hessian of
    the graph without the calls), by name.

    Each comes from its cached library (compiled C, ``casadi.external``) where there is
    one; else it is built in SX for CasADi's virtual machine and listed in
    :attr:`uncompiled` for a build (or, under ``HEXOPT_COMPILE=eager``, compiled now).
    The generated C does the virtual machine's operations in its order: the numbers are
    the same either way.  A library's key is a recipe (:func:`~hexopt.compiled.recipe_key`:
    the interval function's serialization, its varying inputs, the block, hexopt's
    sources), so a cached one is loaded without building its SX function.
    """

    def __init__(self):
        #: ``[(casadi.Function, key)]`` built for the virtual machine, not compiled
        self.uncompiled = []
        #: ``[(casadi.Function, key)]`` as ``uncompiled``, but compiled only once their
        #: cost uncompiled passes :data:`DEFERRED_COMPILE_AFTER_S` (:meth:`tally_deferred`)
        self.deferred = []
        #: names of those loaded from the cache
        self.loaded = []
        #: seconds building each deferred piece took (by key), not yet tallied
        self._build_s = {}

    def function(self, name: str, recipe: tuple, build, deferred: bool = False) -> ca.Function:
        """The piece ``name`` (``build() -> casadi.Function`` named so, if not cached).

        ``deferred``: a piece whose build is dear (minutes of gcc, gigabytes), listed in
        :attr:`deferred` rather than :attr:`uncompiled` and generated with ``avoid_stack``
        (:func:`hexopt.compiled.generate_c`).  Under ``HEXOPT_COMPILE=eager`` it is
        compiled now like any other.
        """
        key = compiled.recipe_key(name, *recipe, *(("avoid_stack",) if deferred else ()),
                                  flags=FLAGS, builder=__name__)
        lib = compiled.load_cached(name, key)  # None when compilation is off
        if lib is not None:
            self.loaded.append(name)
            return lib
        t = time.perf_counter()
        fn = build()
        if deferred:  # a library would spare it: it counts towards the threshold
            self._build_s[key] = time.perf_counter() - t
        if compiled.enabled() and compiled.mode() == "eager":
            ext = compiled.compile_function(fn, FLAGS, key=key, avoid_stack=deferred)
            if ext is not fn:
                self.loaded.append(name)
                return ext
        (self.deferred if deferred else self.uncompiled).append((fn, key))
        return fn

    def all_cached(self) -> bool:
        """Whether every uncompiled piece (not the deferred ones) has a library in the
        cache by now."""
        return all(compiled.is_cached(fn.name(), key) for fn, key in self.uncompiled)

    def tally_deferred(self, calls: int) -> bool:
        """Count the cost of each deferred piece without a library in its tally in the
        cache (:func:`hexopt.compiled.add_uncompiled_time`): the seconds its SX function
        took to build (once), which a library spares, and ``calls`` evaluations in the
        virtual machine (estimated, :data:`VM_SECONDS_PER_INSTRUCTION`).  Start one
        detached build of those whose tally has passed :data:`DEFERRED_COMPILE_AFTER_S`.
        A library built is loaded by the next NLP built on these pieces (the next run).
        Returns whether a build was started."""
        due = []
        for fn, key in self.deferred:
            seconds = self._build_s.pop(key, 0.0) + \
                max(calls, 0) * fn.n_instructions() * VM_SECONDS_PER_INSTRUCTION
            if seconds <= 0 or compiled.is_cached(fn.name(), key):
                continue
            if compiled.add_uncompiled_time(fn.name(), key, seconds) >= DEFERRED_COMPILE_AFTER_S:
                due.append((fn, key))
        return bool(due) and compiled.start_function_builds(due, FLAGS, avoid_stack=True)


def _digest(fn: ca.Function) -> str:
    """Hash of a function's serialization (what it computes, exactly)."""
    return hashlib.sha256(fn.serialize().encode()).hexdigest()


def _mapped(fn: ca.Function, n: int) -> ca.Function:
    """``fn.map(n)``, its intervals shared among :data:`THREADS` threads."""
    return fn.map(n, "thread", THREADS) if THREADS > 1 and n > 1 else fn.map(n)


class NotStructured(ValueError):
    """The NLP does not have the structure the assembly needs (the reason is the text)."""


def _block(expr, fn: ca.Function, i: int, n: int, k: int):
    """Interval k's value of input i of ``fn.map(n)``: its own columns, or the shared input."""
    width = fn.size2_in(i)
    if expr.shape[1] == width * n and n > 1:
        return ca.vec(expr[:, k * width:(k + 1) * width])
    return ca.vec(expr)


def _varying_entries(fn: ca.Function, i: int, expr, x, n: int):
    """Entries (of the vec of one interval's input i) that depend on x in some interval."""
    found = set()
    for k in range(n):
        J = ca.jacobian(_block(expr, fn, i, n, k), x).sparsity()
        found.update(J.get_triplet()[0])
    return sorted(found)


def _constant(expr, symbols) -> ca.DM:
    if ca.depends_on(expr, ca.vertcat(*[ca.vec(s) for s in symbols])):
        raise NotStructured("a mapped call's inputs are not affine in the variables")
    return ca.evalf(expr)


class _Intervals:
    """One call's per-interval view: the varying input entries, the constant Jacobians
    A_k = du_k/dx, and the vec indices of interval k's outputs."""

    def __init__(self, call, x, p):
        fn, n = call.function, call.n
        self.fn, self.n = fn, n
        self.varying = [_varying_entries(fn, i, e, x, n) for i, e in enumerate(call.inputs)]
        self.A = []
        for k in range(n):
            u_k = ca.vertcat(*[_block(e, fn, i, n, k)[rows] for i, (e, rows)
                               in enumerate(zip(call.inputs, self.varying)) if rows])
            self.A.append(_constant(ca.jacobian(u_k, x), [x, p]))
        #: what decides the interval's derivative functions (their libraries' recipe)
        self.recipe = (_digest(fn), repr(self.varying))

    def symbols(self):
        """SX inputs of one interval and the vector u of their varying entries."""
        ins = [ca.SX.sym(self.fn.name_in(i), self.fn.sparsity_in(i))
               for i in range(self.fn.n_in())]
        u = ca.vertcat(*[ca.vec(ins[i])[rows] for i, rows in enumerate(self.varying) if rows])
        return ins, u

    def output_block(self, j: int, k: int) -> slice:
        """Interval k's entries in the vec of the map's output j."""
        m = self.fn.numel_out(j)
        return slice(k * m, (k + 1) * m)


def _interval_hessian(iv: _Intervals, pieces: Pieces) -> list:
    """``[(columns, function)]``, ``function: (inputs..., mu_outputs...) -> those columns
    of d2(mu' fn)/du2`` of one interval (u: the varying entries of its inputs, in order),
    dense: one function of the whole Hessian, or blocks of its columns if it is large
    (:data:`SPLIT_INSTRUCTIONS`)."""
    fn = iv.fn
    ins, u = iv.symbols()
    mus = [ca.SX.sym(f"mu_{fn.name_out(j)}", fn.sparsity_out(j)) for j in range(fn.n_out())]
    lag = sum(ca.dot(m, o) for m, o in zip(mus, fn.call(ins)))
    grad, n, name = ca.gradient(lag, u), u.shape[0], f"hess_{fn.name()}"
    estimate = ca.Function("gradient", ins + mus, [grad]).n_instructions() * n
    if estimate <= SPLIT_INSTRUCTIONS:
        whole = lambda: ca.Function(name, ins + mus, [ca.densify(ca.hessian(lag, u)[0])])
        return [(slice(0, n), pieces.function(name, iv.recipe, whole))]
    k = math.ceil(estimate / BLOCK_INSTRUCTIONS)
    edges = [round(i * n / k) for i in range(k + 1)]
    blocks = []
    for q, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        block = lambda bn=f"{name}_{q}", a=a, b=b: ca.Function(
            bn, ins + mus, [ca.densify(ca.jacobian(grad, u[a:b]))])
        blocks.append((slice(a, b), pieces.function(f"{name}_{q}",
                                                    (*iv.recipe, f"columns {a}:{b} of {n}"),
                                                    block)))
    return blocks


def _interval_jacobian(iv: _Intervals, pieces: Pieces) -> ca.Function:
    """``inputs... -> d(vec outputs)/du`` of one interval, dense."""
    fn = iv.fn

    def build():
        ins, u = iv.symbols()
        out = ca.vertcat(*[ca.vec(o) for o in fn.call(ins)])
        return ca.Function(f"jac_{fn.name()}", ins, [ca.densify(ca.jacobian(out, u))])

    return pieces.function(f"jac_{fn.name()}", iv.recipe, build)


def _without_calls(x, p, exprs, calls):
    """``exprs`` with the calls' outputs replaced by symbols Z (one per output).

    Raises NotStructured if a call is still in the graph (its outputs were reached through
    other MX nodes than the recorded ones): its derivatives would then be counted twice.
    """
    outs = [o for c in calls for o in c.outputs]
    Z = [ca.MX.sym(f"Z{i}", o.sparsity()) for i, o in enumerate(outs)]
    subs = ca.graph_substitute(list(exprs), outs, Z)
    maps = {f"map{c.n}_{c.function.name()}" for c in calls}
    graph = ca.Function("without_calls", [x, p, *Z], subs)
    for k in range(graph.n_instructions()):
        node = graph.instruction_MX(k)
        if node.is_call() and node.which_function().name() in maps:
            raise NotStructured(f"{node.which_function().name()} is still in the graph")
    return outs, Z, subs


def _sx_like(symbols):
    """SX symbols of the shapes of ``symbols`` (MX symbols or concatenations of them)."""
    return [ca.SX.sym(f"a{i}", s.sparsity()) for i, s in enumerate(symbols)]


class AssembledDerivatives:
    """The assembled ``jac_g`` and ``hess_lag`` of one NLP with mapped ``calls``, sharing
    the per-interval views and :class:`Pieces` (:attr:`pieces`: which are compiled).

    Parameters
    ----------
    x, p : MX symbols
    calls : sequence of MappedCall
        Calls whose outputs the graph of f and g uses.
    """

    def __init__(self, x, p, calls):
        self.x, self.p, self.calls = x, p, tuple(calls)
        self.pieces = Pieces()
        self._intervals = None

    @property
    def intervals(self) -> list:
        """One :class:`_Intervals` per call (built once)."""
        if self._intervals is None:
            self._intervals = [_Intervals(c, self.x, self.p) for c in self.calls]
        return self._intervals

    def jacobian(self, g) -> ca.Function:
        """``(x, p) -> (g, dg/dx)``, the signature of nlpsol's ``jac_g``: dg/dx|_Z from the
        graph without the calls plus sum_k C_k J_k A_k, C = dg/dZ (constant), J_k the
        interval Jacobians (module docstring).

        Raises
        ------
        NotStructured
            If g is not affine in the calls' outputs or their inputs are not affine in x.
        """
        x, p, calls = self.x, self.p, self.calls
        outs, Z, (g_z,) = _without_calls(x, p, [g], calls)
        rest = ca.Function("g_rest", [x, p, *Z], [g_z]).expand()
        xs, ps, *Zs = _sx_like([x, p, *Z])
        gs = rest(xs, ps, *Zs)
        C = [ca.jacobian(gs, ca.vec(z)) for z in Zs]
        if any(ca.depends_on(c, ca.vertcat(xs, ps, *[ca.vec(z) for z in Zs])) for c in C):
            raise NotStructured("the constraints are not affine in the mapped calls' outputs")
        C = [ca.evalf(c) for c in C]
        jac_rest = self.pieces.function(
            "jac_rest", (_digest(rest),),
            lambda: ca.Function("jac_rest", [xs, ps, *Zs], [gs, ca.jacobian(gs, xs)]))
        g_val, total = jac_rest(x, p, *outs)
        j = 0
        for c, iv in zip(calls, self.intervals):
            J_map = _mapped(_interval_jacobian(iv, self.pieces), c.n)(*c.inputs)
            d = J_map.shape[1] // c.n
            Cc = C[j:j + len(c.outputs)]
            j += len(c.outputs)
            for k in range(c.n):
                C_k = ca.horzcat(*[Cj[:, iv.output_block(jj, k)] for jj, Cj in enumerate(Cc)])
                total = total + ca.mtimes([C_k, J_map[:, k * d:(k + 1) * d], iv.A[k]])
        return ca.Function("jac_g", [x, p], [g_val, total], ["x", "p"], ["g", "jac_g_x"])

    def hessian(self, f, g) -> ca.Function:
        """``(x, p, lam_f, lam_g) -> triu(d2L/dx2)``, the signature of nlpsol's
        ``hess_lag``, of the objective ``f`` and constraints ``g`` (MX of x and p).

        Raises
        ------
        NotStructured
            If L is not affine in the calls' outputs or their inputs are not affine in x.
        """
        x, p, calls = self.x, self.p, self.calls
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
        outs, Z, (f_z, g_z) = _without_calls(x, p, [f, g], calls)
        lag = lam_f * f_z + ca.dot(lam_g, g_z)
        # the graph without the calls, in SX: its Hessian in x and the multipliers of Z
        # (498 k instructions and 13 MB of C on oc_max_margin.yaml, 1.3 ms a call in the
        # virtual machine, once per Hessian; compiled at -O1 0.6 ms after 5 min of gcc and
        # 5 GB: a deferred piece, compiled only once it has cost a minute uncompiled)
        rest = ca.Function("lagrangian_rest", [x, p, lam_f, lam_g, *Z], [lag]).expand()
        xs, ps, lfs, lgs, *Zs = _sx_like([x, p, lam_f, lam_g, *Z])
        lag_s = rest(xs, ps, lfs, lgs, *Zs)
        mus = [ca.reshape(ca.gradient(lag_s, z), z.shape) for z in Zs]
        if ca.jacobian(ca.vertcat(*[ca.vec(m) for m in mus]),
                       ca.vertcat(xs, *[ca.vec(z) for z in Zs])).nnz():
            raise NotStructured("the Lagrangian is not affine in the mapped calls' outputs")
        H_rest = self.pieces.function(
            "hess_rest", (_digest(rest),),
            lambda: ca.Function("hess_rest", [xs, ps, lfs, lgs, *Zs],
                                [ca.hessian(lag_s, xs)[0], *mus]), deferred=True)
        total, *mu = H_rest(x, p, lam_f, lam_g, *outs)
        j = 0
        for c, iv in zip(calls, self.intervals):
            mu_c = mu[j:j + len(c.outputs)]
            j += len(c.outputs)
            blocks = [(cols.stop - cols.start, _mapped(fn, c.n)(*c.inputs, *mu_c))
                      for cols, fn in _interval_hessian(iv, self.pieces)]
            for k in range(c.n):
                A = iv.A[k]
                H_k = ca.horzcat(*[H_map[:, k * w:(k + 1) * w] for w, H_map in blocks])
                total = total + ca.mtimes([A.T, H_k, A])
        return ca.Function("hess_lag", [x, p, lam_f, lam_g], [ca.triu(total)],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def constraint_jacobian(x, p, g, calls) -> ca.Function:
    """:meth:`AssembledDerivatives.jacobian` of ``g`` on its own."""
    return AssembledDerivatives(x, p, calls).jacobian(g)


def lagrangian_hessian(x, p, f, g, calls) -> ca.Function:
    """:meth:`AssembledDerivatives.hessian` of ``f`` and ``g`` on its own."""
    return AssembledDerivatives(x, p, calls).hessian(f, g)
