"""Stance dynamics of eqs. (12)-(13) for either tripod, as CasADi functions.

State ``s = (x, y, theta, xdot, ydot, thetadot)`` in the inertial frame [m, m, rad, m/s,
m/s, rad/s].  A stance is described by the stance clock ``tau`` [s], the touchdown state
``td = (x_td, y_td, theta_td)`` that anchors the feet, and ``sigma`` = +1 (left tripod,
legs 1-3) or -1 (right tripod, legs 4-6: feet mirrored, same inputs by eq. (3)).

The model is built once per structure (harmonics and feet convention) by :func:`model`;
every numeric parameter enters through ``p``, whose entries the model's
:class:`~hexopt.params.ParamLayout` names (``mdl.layout``, by default
:data:`~hexopt.params.LAYOUT`).  The physics reads ``p`` only by name
(``mdl.layout.view(p).m_kg``), and the axial leg force is one replaceable function
(``leg_force``), so a model with another force law or more parameters is
``Model(harmonics, convention, layout=LAYOUT.with_parameter(...), leg_force=...)``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from hexopt.model.inputs import design_forces, design_path, inputs, omega
from hexopt.params import LAYOUT, ParamLayout, Params, ParamView


@dataclass(frozen=True)
class Leg:
    """One stance leg as the force law sees it (CasADi expressions).

    The leg is the straight line from the foot P_i to the hip H_i = r + d_i e2.

    Attributes
    ----------
    index : int
        0-2: the leg's place in its tripod (legs 1-3, or 4-6 for ``sigma`` = -1).
    sigma : SX
        +1 left tripod, -1 right tripod.
    q : tuple of 2 SX
        H_i - P_i in the inertial frame [m].
    L : SX
        Leg length |q| [m].
    d : SX
        Hip offset d_i(tau) along e2 [m], eq. (10).
    l : SX
        Rest length l_i(tau) [m], eq. (11).
    s, tau : SX
        The state (6,) and stance clock [s] the expressions depend on (for :meth:`rate`).
    """

    index: int
    sigma: object
    q: tuple
    L: object
    d: object
    l: object
    s: object
    tau: object

    def rate(self, expr):
        """Time derivative [unit/s] of ``expr`` along the motion.

        d/dt = sum_j (ds_j/dt) d/ds_j + d/dtau with ds/dt = (xdot, ydot, thetadot, ...):
        only the positions of ``s`` enter the leg geometry, so the accelerations are not
        needed.
        """
        vel = ca.vertcat(self.s[3], self.s[4], self.s[5], 0, 0, 0)
        return ca.jtimes(expr, self.s, vel) + ca.jacobian(expr, self.tau)

    @property
    def L_dot(self):
        """dL/dt [m/s]: rate of change of the leg length (> 0 when the leg lengthens)."""
        return self.rate(self.L)

    @property
    def l_dot(self):
        """dl/dt [m/s]: rate of change of the rest length.

        l_i has corners where its design force |sin(C_x Omega tau)| vanishes, at
        touchdown and at the kink tau = pi/Omega; there the derivative of ``fabs`` is
        CasADi's sign(0) = 0, not the one-sided slope.  A force law that uses ``l_dot``
        (a damper on the compression l - L, say) thus jumps at touchdown, which the
        fixed-step RK4 of the transcription integrates to first order only.
        """
        return self.rate(self.l)


def spring_force(pv: ParamView, leg: Leg):
    """Axial force of the linear leg spring, eq. (2): F = k (l - L) [N], > 0 in compression.

    Parameters
    ----------
    pv : ParamView
        The stance tripod's view of ``p`` (``layout.view(p).tripod(sigma)``).
    leg : Leg
    """
    return pv.k_N_per_m * (leg.l - leg.L)


def paper_inputs(tau, pv: ParamView, harmonics, sigma):
    """The paper's inputs d_i, l_i of eqs. (10)-(11): the same for both tripods (eq. 3)."""
    return inputs(tau, pv, harmonics)


def _legs(s, tau, td, sigma, p, harmonics, convention, layout=LAYOUT, leg_force=spring_force,
          input_law=paper_inputs):
    """Per-leg geometry and forces; returns dicts of CasADi expressions (lists of 3)."""
    pv = layout.view(p)
    tri = pv.tripod(sigma)
    x, y, th = s[0], s[1], s[2]
    d, l = input_law(tau, pv, harmonics, sigma)
    e2 = (-ca.sin(th), ca.cos(th))
    # Feet fixed in space at touchdown (Table 2); "printed" rotates them with the body.
    th_feet = td[2] if convention == "physical" else th
    c, sn = ca.cos(th_feet), ca.sin(th_feet)
    out = {k: [] for k in ("F", "Fx", "Fy", "M", "qx", "qy", "d", "l", "px", "py")}
    for i, (be1, be2) in enumerate(tri.feet):
        px = td[0] + be1 * c - be2 * sn
        py = td[1] + be1 * sn + be2 * c
        qx = x + d[i] * e2[0] - px
        qy = y + d[i] * e2[1] - py
        L = ca.sqrt(qx ** 2 + qy ** 2)
        F = leg_force(tri, Leg(i, sigma, (qx, qy), L, d[i], l[i], s, tau))  # axial, eq. (2)
        Fx, Fy = F * qx / L, F * qy / L
        M = d[i] * (e2[0] * Fy - e2[1] * Fx)  # = -d F (qx cos th + qy sin th)/|q|, eq. (13)
        for key, val in zip(out, (F, Fx, Fy, M, qx, qy, d[i], l[i], px, py)):
            out[key].append(val)
    return out


class Model:
    """CasADi functions of one model structure.

    Parameters
    ----------
    harmonics : tuple of 3 (C_x, C_y) pairs
        Harmonic numbers of eq. (1) (they fix the symbolic structure).
    convention : {"physical", "printed"}
        Feet reading (``Params.feet_convention``).
    layout : ParamLayout
        Names of the entries of ``p`` (default :data:`~hexopt.params.LAYOUT`); every
        function takes ``p`` of ``layout.size`` entries.
    leg_force : callable or None
        ``leg_force(pv, leg) -> F``: the axial force [N] (> 0 in compression) of one leg
        from the stance tripod's view ``pv`` of ``p`` and its :class:`Leg`; None is the
        linear spring of eq. (2), :func:`spring_force`.
    input_law : callable or None
        ``input_law(tau, pv, harmonics, sigma) -> (d, l)``: the hip positions d_i(tau) [m]
        and rest lengths l_i(tau) [m] of the stance tripod's three legs (lists of 3 SX)
        from the view ``pv`` of ``p`` (not the tripod's), for tripod ``sigma`` (SX);
        None is the paper's eqs. (10)-(11), :func:`paper_inputs`.  Free actuation
        schedules (:mod:`hexopt.design.actuation`) enter here.

    Attributes
    ----------
    layout : ParamLayout
    standard : bool
        Whether this is the paper's model: the standard layout and the spring force.
    rhs : casadi.Function
        ``(s[6], tau, td[3], sigma, p) -> sdot[6]``, eqs. (12)-(13).
    forces : casadi.Function
        ``(s, tau, td, sigma, p) -> F[3]``: axial leg forces [N] of the stance tripod.
    outputs : casadi.Function
        ``(s, tau, td, sigma, p) -> (F[3], Fx[3], Fy[3], M_com[3], M_joint[3], d[3],
        l[3])``; forces in N, moments in N m, d and l in m.  M_joint is about the
        coxa-femur points ``joints`` of ``p`` (legs 1-3 in body coordinates, mirrored for
        sigma = -1).
    design : casadi.Function
        ``(tau, p) -> (x, y, xdot, ydot, Fx[3], Fy[3], d[3], l[3])`` on the design path.
    actuation : casadi.Function
        ``(tau, sigma, p) -> (d[3], l[3], d_dot[3], l_dot[3])``: the inputs the dynamics
        use (``input_law``) [m] and their stance-time rates [m/s] (at the corners of
        |sin| in eq. (11) CasADi's sign(0) = 0 is taken for the slope).
    """

    def __init__(self, harmonics, convention, layout: ParamLayout = LAYOUT, leg_force=None,
                 input_law=None):
        self.harmonics, self.convention, self.layout = harmonics, convention, layout
        self.standard = layout == LAYOUT and leg_force in (None, spring_force) \
            and input_law in (None, paper_inputs)
        self.leg_force = leg_force or spring_force
        self.input_law = input_law or paper_inputs
        s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), layout.sym("p")
        tau, sigma = ca.SX.sym("tau"), ca.SX.sym("sigma")
        legs = _legs(s, tau, td, sigma, p, harmonics, convention, layout, self.leg_force,
                     self.input_law)
        pv = layout.view(p)
        Fx, Fy, M = sum(legs["Fx"]), sum(legs["Fy"]), sum(legs["M"])
        sdot = ca.vertcat(s[3], s[4], s[5], Fx / pv.m_kg, Fy / pv.m_kg, M / pv.I_kg_m2)
        args, names = [s, tau, td, sigma, p], ["s", "tau", "td", "sigma", "p"]
        self.rhs = ca.Function("rhs", args, [sdot], names, ["sdot"])
        self.forces = ca.Function("forces", args, [ca.vertcat(*legs["F"])], names, ["F"])
        th = s[2]
        mj = []
        for i, (ce1, ce2) in enumerate(pv.tripod(sigma).joints):
            # Joint J = r + R(theta) c_i; the force line passes through the hip, so the
            # moment about J is (hip - J) x F.
            rx = legs["d"][i] * -ca.sin(th) - (ce1 * ca.cos(th) - ce2 * ca.sin(th))
            ry = legs["d"][i] * ca.cos(th) - (ce1 * ca.sin(th) + ce2 * ca.cos(th))
            mj.append(rx * legs["Fy"][i] - ry * legs["Fx"][i])
        self.outputs = ca.Function(
            "outputs", args,
            [ca.vertcat(*legs[k]) for k in ("F", "Fx", "Fy", "M")] + [ca.vertcat(*mj)]
            + [ca.vertcat(*legs["d"]), ca.vertcat(*legs["l"])],
            names, ["F", "Fx", "Fy", "M_com", "M_joint", "d", "l"])
        xd, yd, vxd, vyd = design_path(tau, pv, harmonics)
        fd = design_forces(tau, pv, harmonics)
        d, l = inputs(tau, pv, harmonics)
        da, la = self.input_law(tau, pv, harmonics, sigma)
        self.actuation = ca.Function(
            "actuation", [tau, sigma, p],
            [ca.vertcat(*da), ca.vertcat(*la), ca.jacobian(ca.vertcat(*da), tau),
             ca.jacobian(ca.vertcat(*la), tau)],
            ["tau", "sigma", "p"], ["d", "l", "d_dot", "l_dot"])
        self.design = ca.Function(
            "design", [tau, p],
            [xd, yd, vxd, vyd, ca.vertcat(*[f[0] for f in fd]), ca.vertcat(*[f[1] for f in fd]),
             ca.vertcat(*d), ca.vertcat(*l)],
            ["tau", "p"], ["x", "y", "xdot", "ydot", "Fx", "Fy", "d", "l"])

    def omega(self, p):
        """Stride angular frequency Omega = 2 pi f [rad/s] of ``p`` (symbolic or numeric)."""
        return omega(self.layout.view(p))

    def recipe(self, *parts) -> tuple | None:
        """Strings naming a function hexopt builds from this model and ``parts`` (its other
        arguments, as strings), for :func:`hexopt.compiled.recipe_key`; None for a model
        with its own physics or parameters, which may be built from code outside hexopt.

        The paper's model is decided by its harmonics and convention (and hexopt's code).
        """
        if not self.standard:
            return None
        return (repr((self.harmonics, self.convention)), *parts)


def recipe_of(mdl, *parts) -> tuple | None:
    """:meth:`Model.recipe` of ``mdl``; None for another object with Model's functions (e.g.
    :class:`hexopt.design.alternatives.AltModel`), whose functions are named by their
    serialization."""
    return mdl.recipe(*parts) if isinstance(mdl, Model) else None


@functools.lru_cache(maxsize=None)
def _model(harmonics, convention):
    return Model(harmonics, convention)


def model(params: Params) -> Model:
    """The (cached) CasADi model of the paper for the structure of ``params``."""
    return _model(*params.structure_key())


def mirror_state(s):
    """Reflection about the inertial y axis: (x, y, th, xd, yd, thd) -> (-x, y, -th, -xd, yd, -thd)."""
    return [-s[0], s[1], -s[2], -s[3], s[4], -s[5]]
