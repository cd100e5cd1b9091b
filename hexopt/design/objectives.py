"""Symbolic design objectives built on the node variables of a symmetric gait NLP.

Everything here takes the symbolic pieces ``nlp.sym`` of a
:class:`~hexopt.transcription.periodic.GaitNLP` (``formulation="symmetric"``: one left
stance whose reflected liftoff state is the touchdown state) and returns CasADi MX
expressions of its decision variables, so that Ipopt sees exact derivatives.

Half-stride Jacobian
    With the reflection S = diag(-1, 1, -1, -1, 1, -1) and H the left-stance map
    (touchdown state -> liftoff state), the right stance is S H S, so the full stride is
    P = (S H)(S H) = G o G with G = S H.  At a symmetric fixed point DP = DG^2 and the
    nontrivial eigenvalues of the full-stride map are the squares of those of the reduced
    3x3 block of DG in section coordinates (v, delta, omega) (the theta column of DG is
    -e_theta by rotation invariance, so the block decouples).  Only the touchdown
    velocities move under (v, delta, omega), so DG follows from the sensitivities
    Y_k = d node_k / d(xdot0, ydot0, thetadot0, T) (6 x 4) of the shooting nodes,

        Y_0 = [e_4 e_5 e_6 | 0],   Y_{k+1} = A_k Y_k + c_k e_T^T,

    with ``A_k`` the derivative of the interval map with respect to its start state and
    ``c_k`` its derivative with respect to T through the interval start time and length --
    the multiple-shooting form of the implicit function theorem of
    :mod:`hexopt.maps.poincare`, which builds it.  The Y_k are *lifted*: NLP variables tied by the
    recursion as equality constraints, which keeps the Hessian sparse.  The guard
    F_j(s_end, T) = 0 gives dT/dv0 = -g_v / g_T, the event-time (saltation) correction.

Jury conditions
    All roots of the monic cubic lambda^3 + a2 lambda^2 + a1 lambda + a0 lie in
    |lambda| <= rho iff the polynomial of lambda / rho is Schur stable: six smooth
    inequalities in (rho, a2, a1, a0), each >= 0 (:func:`jury_conditions`).

Inside an NLP these conditions are named constraint terms (:func:`margin_constraints`:
``root_factor``/``root_bounds`` of the deflated form, or ``jury``), so a solve can read or
rebound them by name.
"""

from __future__ import annotations


import casadi as ca
import numpy as np

from hexopt.maps.poincare import lifted_half_stride_jacobian
from hexopt.model.dynamics import Model
from hexopt.transcription.periodic import mean_speed as _mean_speed
from hexopt.transcription.terms import Constraint


def stance_times(nlp, k=0):
    """Interval start times and lengths [s] of stance ``k`` (lists of MX)."""
    st, grid = nlp.sym["stances"][k], nlp.grids[k]
    return grid.taus_and_steps(st["T"], nlp.mdl.omega(nlp.sym["p"]))


class HalfStrideJacobian:
    """Reduced 3x3 Jacobian of G = S H of a symmetric gait NLP, with lifted sensitivities.

    The NLP face of :func:`hexopt.maps.poincare.lifted_half_stride_jacobian`: the
    sensitivities Y_k = d node_k / d(xdot0, ydot0, thetadot0, T) of every node are decision
    variables (``Y``, shape (6, 4 n)) tied to the nodes by the recursion ``residual`` = 0,
    which keeps the Lagrangian Hessian sparse.

    Parameters
    ----------
    nlp : GaitNLP
        A ``"symmetric"`` NLP (one left stance).
    lift : int
        Index 0-2 (within the tripod) of the leg whose force defines liftoff.

    Attributes
    ----------
    Y : MX symbol, shape (6, 4 n)
    residual : MX, shape (24 n,)
        Zero when Y holds the sensitivities of the nodes.
    DG : MX, shape (3, 3)
        d(v', delta', omega') / d(v, delta, omega) of the half-stride map with reflection.
    """

    def __init__(self, nlp, lift: int):
        if nlp.formulation != "symmetric":
            raise ValueError("HalfStrideJacobian needs the 'symmetric' formulation")
        st = nlp.sym["stances"][0]
        taus, hs = stance_times(nlp)
        self.calls = []  # the recursion's map (MappedCall), for assembled derivatives
        lifted = lifted_half_stride_jacobian(nlp.mdl, nlp.grids[0], st["s0"], st["nodes"],
                                             st["T"], st["sigma"], nlp.sym["p"], lift, taus, hs,
                                             self.calls)
        self.Y, self.residual, self.DG = lifted.Y, lifted.residual, lifted.DG
        self._Y_sequential = lifted.Y_sequential

    def initial_Y(self, nlp, p_par, w, p):
        """Numeric Y for decision vector ``w`` and parameters ``p`` (forward recursion)."""
        f = ca.Function("Y_seq", [nlp.w, p_par], [self._Y_sequential])
        return np.asarray(f(w, p))


def charpoly3(A):
    """Coefficients (a2, a1, a0) of det(lambda I - A) = lambda^3 + a2 lambda^2 + a1 lambda + a0."""
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    minors = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0] + A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
              + A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
    return -tr, minors, -ca.det(A)


def jury_conditions(rho, a2, a1, a0):
    """Six expressions, all >= 0 iff every root of the cubic lies in |lambda| <= rho.

    They are the Jury conditions of the scaled cubic mu^3 + c2 mu^2 + c1 mu + c0
    (mu = lambda / rho, c2 = a2/rho, c1 = a1/rho^2, c0 = a0/rho^3): P(1) >= 0,
    -P(-1) >= 0, 1 -+ c0 >= 0 and 1 - c0^2 -+ (c0 c2 - c1) >= 0.  They are kept in this
    O(1) form on purpose: multiplied through by rho^3 or rho^6 they become polynomial but
    vanish with rho, and Ipopt then "satisfies" them within its constraint tolerance at a
    tiny rho once one root is zero (c0 = 0).  Keep rho bounded away from 0.
    """
    c2, c1, c0 = a2 / rho, a1 / (rho * rho), a0 / (rho * rho * rho)
    e = c0 * c2 - c1
    return ca.vertcat(1 + c2 + c1 + c0,
                      1 - c2 + c1 - c0,
                      1 - c0,
                      1 + c0,
                      1 - c0 * c0 - e,
                      1 - c0 * c0 + e)


def deflated_root_conditions(rho, a2, a1, a0, lam, b1, b0):
    """Roots of the cubic in |lambda| <= rho through a real root and a quadratic factor.

    Every real cubic has a real root ``lam``; with
    lambda^3 + a2 lambda^2 + a1 lambda + a0 = (lambda - lam)(lambda^2 + b1 lambda + b0)
    (three ``equalities``, zero when (lam, b1, b0) factor the cubic) the roots lie in
    |lambda| <= rho iff |lam| <= rho and the quadratic's Jury conditions hold:
    rho^2 - b0 >= 0 and rho^2 -+ b1 rho + b0 >= 0 (``inequalities``, all >= 0).

    Unlike :func:`jury_conditions` these stay independent when all three roots reach the
    circle together (a real root and a complex pair on |lambda| = rho activate two
    conditions, not four), which is where a spectral-radius minimum usually sits, and
    rho enters only polynomially.  The factorisation degenerates only if ``lam`` is also a
    root of the quadratic.

    Returns
    -------
    equalities : MX, shape (3,)
    inequalities : MX, shape (5,)
    """
    eq = ca.vertcat(a2 - (b1 - lam), a1 - (b0 - lam * b1), a0 + lam * b0)
    r2 = rho * rho
    ineq = ca.vertcat(rho - lam, rho + lam, r2 - b0, r2 + b1 * rho + b0, r2 - b1 * rho + b0)
    return eq, ineq


def margin_constraints(rho, DG, form="deflated", z=None) -> list:
    """Named constraint terms "every eigenvalue of the 3x3 ``DG`` in |lambda| <= rho".

    Parameters
    ----------
    rho : MX
        The radius bound (a decision variable).
    DG : MX (3, 3)
        E.g. :attr:`HalfStrideJacobian.DG`.
    form : {"deflated", "jury"}
        ``deflated``: :func:`deflated_root_conditions` with ``z`` = (lam, b1, b0), decision
        variables (terms ``root_factor`` = 0 and ``root_bounds`` >= 0); ``jury``:
        :func:`jury_conditions` (term ``jury`` >= 0).

    Returns
    -------
    list of Constraint
    """
    a2, a1, a0 = charpoly3(DG)
    if form == "deflated":
        eq, ineq = deflated_root_conditions(rho, a2, a1, a0, z[0], z[1], z[2])
        return [Constraint("root_factor", eq, 0.0, 0.0),
                Constraint("root_bounds", ineq, 0.0, np.inf)]
    if form == "jury":
        return [Constraint("jury", jury_conditions(rho, a2, a1, a0), 0.0, np.inf)]
    raise ValueError(f"form = {form!r}: 'deflated' or 'jury'")


def deflation_start(DG):
    """Initial (lam, b1, b0) for :func:`deflated_root_conditions` from a numeric 3x3 DG."""
    ev = np.linalg.eigvals(np.asarray(DG, float))
    real = ev[np.abs(ev.imag) <= 1e-12 * max(1.0, np.abs(ev).max())].real
    lam = float(real[np.argmax(np.abs(real))]) if real.size else float(ev[np.argmin(np.abs(ev.imag))].real)
    a2, a1, _ = -np.trace(DG), 0.5 * (np.trace(DG) ** 2 - np.trace(DG @ DG)), None
    b1 = a2 + lam
    return lam, b1, a1 + lam * b1


def node_times(nlp, k=0):
    """Stance times [s] of node 0 (touchdown) and of every node of stance ``k`` (MX list)."""
    taus, hs = stance_times(nlp, k)
    return [ca.MX(0)] + [t + h for t, h in zip(taus, hs)]


def node_joint_moments(nlp, k=0, mdl: Model | None = None):
    """Coxa-femur moments [N m] of the stance tripod at touchdown and every node.

    Returns an MX of shape (3, n_intervals + 1): legs along rows, nodes along columns.
    The joint points are the ``joints`` entries of the NLP's ``p`` (legs 1-3 in body
    coordinates [m], ``Params.joints``).
    """
    mdl = mdl or nlp.mdl
    st = nlp.sym["stances"][k]
    times = node_times(nlp, k)
    states = ca.horzcat(st["s0"], st["nodes"])
    out = mdl.outputs.map(len(times))(states, ca.horzcat(*times), st["s0"][:3], st["sigma"],
                                      nlp.sym["p"])
    return out[4]


def quadrature_weights(nlp, k=0):
    """Weights (MX list) of the composite Simpson rule on the nodes of stance ``k``.

    Each segment of equal intervals (before and after the kink node) uses Simpson's rule
    when its number of intervals is even, the trapezoidal rule otherwise.
    """
    grid = nlp.grids[k]
    _, hs = stance_times(nlp, k)
    segments = [(0, grid.n)] + ([(grid.n, grid.n_after)] if grid.kink else [])
    w = [ca.MX(0)] * (grid.n_intervals + 1)
    for start, m in segments:
        h = hs[start]
        if m % 2 == 0:
            coef = [1.0] + [4.0 if j % 2 else 2.0 for j in range(1, m)] + [1.0]
            scale = h / 3.0
        else:
            coef = [1.0] + [2.0] * (m - 1) + [1.0]
            scale = h / 2.0
        for j, c in enumerate(coef):
            w[start + j] = w[start + j] + c * scale
    return w


def stride_moment_cost(nlp, k=0):
    """Stride integral of the summed squared coxa-femur moments [N^2 m^2 s] (MX).

    Simpson quadrature over the shooting nodes of the left stance, doubled: in a symmetric
    gait the right stance is its mirror image with equal squared moments.
    """
    Mj = node_joint_moments(nlp, k)
    sq = ca.sum1(Mj * Mj)
    w = quadrature_weights(nlp, k)
    return 2.0 * sum(wi * sq[i] for i, wi in enumerate(w))


def mean_speed(nlp):
    """True forward speed <v> [m/s] of the gait (:func:`hexopt.transcription.periodic.
    mean_speed`; symmetric: the half stride advances y_end)."""
    return _mean_speed(nlp)
