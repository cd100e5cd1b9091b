"""Symbolic measures of a gait NLP with free actuation, on its shooting nodes.

Each function takes a :class:`~hexopt.transcription.periodic.GaitNLP` built on an
actuation model (:func:`~hexopt.design.actuation.model.actuation_model`) and returns MX
expressions of its decision variables.  Stride integrals use the Simpson weights of
:func:`hexopt.design.objectives.quadrature_weights` on the nodes of each stance (touchdown
node included); a symmetric NLP's one stance counts twice (the right stance is its mirror
image, with equal work, moments and force deviations).

Positive actuator work (docs/design.md, Optimal control of the actuation)
    Each leg has two actuators: the rest-length actuator, power P_l = F dl/dt (F the axial
    force, > 0 in compression), and the hip slider along the body axis, power
    P_d = -(F_body . e2) dd/dt (F_body the leg's force on the body).  Their sum is the
    rate of change of the body's kinetic energy plus the springs' elastic energy, so
    P_l + P_d over the legs is exactly what the actuators put in.  The positive work of a
    stride is the stride integral of sum over the six actuators of max(0, P); inside the
    NLP max(0, P) is smoothed to (P + sqrt(P^2 + eps^2)) / 2.

Force deviation
    Each body-frame foot-force component of each stance leg is compared with the
    Table 1 pattern A sin(C Omega tau) at the same stance time, scaled by that component's
    peak |A|: ``force_deviation`` is the vector of these ratios at every node (the band
    constraint bounds each one), ``force_deviation_rms`` the RMS over the stride and the
    six components, sqrt((1 / T_stride) int (1/6) sum dev^2 dt) [-].
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from hexopt.design.objectives import node_times, quadrature_weights


@dataclass(frozen=True)
class NodeValues:
    """What the legs of one stance do at its nodes (each MX (3, n + 1), legs along rows).

    Attributes
    ----------
    F : axial forces [N];  Fx_body, Fy_body : body-frame foot forces (e1, e2) [N] on the
    body;  d, l : hip positions and rest lengths [m];  d_dot, l_dot : their rates [m/s];
    P_l, P_d : rest-length and hip-slider powers [W];  dev_x, dev_y : force deviations
    from the design pattern over the peak [-];  M_joint : coxa-femur moments [N m];
    weights : Simpson weights [s] (list of n + 1 MX).
    """

    F: object
    Fx_body: object
    Fy_body: object
    d: object
    l: object
    d_dot: object
    l_dot: object
    P_l: object
    P_d: object
    dev_x: object
    dev_y: object
    M_joint: object
    weights: list


def node_values(nlp, k: int = 0) -> NodeValues:
    """The leg quantities of stance ``k`` at touchdown and every node (:class:`NodeValues`)."""
    mdl, st = nlp.mdl, nlp.sym["stances"][k]
    times = node_times(nlp, k)
    n = len(times)
    tau = ca.horzcat(*times)
    states = ca.horzcat(st["s0"], st["nodes"])
    sigma, p = st["sigma"], nlp.sym["p"]
    F, Fx, Fy, _, Mj, _, _ = mdl.outputs.map(n)(states, tau, st["s0"][:3], sigma, p)
    d, l, d_dot, l_dot = mdl.actuation.map(n)(tau, sigma, p)
    th = states[2, :]
    c, s = ca.repmat(ca.cos(th), 3, 1), ca.repmat(ca.sin(th), 3, 1)
    Fx_b = c * Fx + s * Fy            # e1 . F
    Fy_b = -s * Fx + c * Fy           # e2 . F
    P_l = F * l_dot
    P_d = -Fy_b * d_dot
    design = mdl.design.map(n)(tau, p)
    Fx_d, Fy_d = design[4], design[5]
    pv = mdl.layout.view(p)
    ax = ca.vertcat(*[ca.fabs(a[0]) for a in pv.amplitudes])
    ay = ca.vertcat(*[ca.fabs(a[1]) for a in pv.amplitudes])
    dev_x = (Fx_b - sigma * Fx_d) / ca.repmat(ax, 1, n)
    dev_y = (Fy_b - Fy_d) / ca.repmat(ay, 1, n)
    return NodeValues(F, Fx_b, Fy_b, d, l, d_dot, l_dot, P_l, P_d, dev_x, dev_y, Mj,
                      quadrature_weights(nlp, k))


def _stances(nlp):
    return range(len(nlp.grids))


def _stride_integral(nlp, values, per_node):
    """Stride integral of ``per_node(v)`` (MX (1, n + 1)) over the stances."""
    total = 0
    for k in _stances(nlp):
        v = values[k]
        row = per_node(v)
        total = total + sum(w * row[i] for i, w in enumerate(v.weights))
    return 2.0 * total if nlp.formulation == "symmetric" else total


def smooth_positive(x, eps):
    """(x + sqrt(x^2 + eps^2)) / 2: a smooth max(0, x), within eps / 2 of it."""
    return 0.5 * (x + ca.sqrt(x * x + eps * eps))


def positive_work(nlp, values, eps: float):
    """Positive work of the six actuators over a stride [J], smoothed with ``eps`` [W]."""
    return _stride_integral(nlp, values, lambda v: ca.sum1(smooth_positive(v.P_l, eps)
                                                           + smooth_positive(v.P_d, eps)))


def stride_period(nlp):
    """Stride period [s] (MX)."""
    T = sum(nlp.durations)
    return 2.0 * T if nlp.formulation == "symmetric" else T


def force_deviation_ms(nlp, values):
    """Mean square force deviation over the stride and the six components [-] (MX)."""
    integral = _stride_integral(nlp, values, lambda v: ca.sum1(v.dev_x ** 2 + v.dev_y ** 2) / 6.0)
    return integral / stride_period(nlp)


def moment_cost(nlp, values):
    """Stride integral of the summed squared coxa-femur moments [N^2 m^2 s] (MX)."""
    return _stride_integral(nlp, values, lambda v: ca.sum1(v.M_joint ** 2))


def stacked(values, attr):
    """One attribute of every stance's :class:`NodeValues`, vec'd and stacked (MX column)."""
    return ca.vertcat(*[ca.vec(getattr(v, attr)) for v in values])
