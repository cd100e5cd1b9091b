"""Stance dynamics of eqs. (12)-(13) for either tripod, as CasADi functions.

State ``s = (x, y, theta, xdot, ydot, thetadot)`` in the inertial frame [m, m, rad, m/s,
m/s, rad/s].  A stance is described by the stance clock ``tau`` [s], the touchdown state
``td = (x_td, y_td, theta_td)`` that anchors the feet, and ``sigma`` = +1 (left tripod,
legs 1-3) or -1 (right tripod, legs 4-6: feet mirrored, same inputs by eq. (3)).

The model is built once per structure (harmonics and feet convention) by :func:`model`;
every numeric parameter enters through ``p`` (see ``parameter_vector``).
"""

from __future__ import annotations

import functools

import casadi as ca

from hexopt.model.inputs import P, design_forces, design_path, inputs
from hexopt.params import N_PARAM, Params


def _legs(s, tau, td, sigma, p, harmonics, convention):
    """Per-leg geometry and forces; returns dicts of CasADi expressions (lists of 3)."""
    pv = P.split(p)
    x, y, th = s[0], s[1], s[2]
    d, l = inputs(tau, pv, harmonics)
    e2 = (-ca.sin(th), ca.cos(th))
    # Feet fixed in space at touchdown (Table 2); "printed" rotates them with the body.
    th_feet = td[2] if convention == "physical" else th
    c, sn = ca.cos(th_feet), ca.sin(th_feet)
    out = {k: [] for k in ("F", "Fx", "Fy", "M", "qx", "qy", "d", "l", "px", "py")}
    for i in range(3):
        be1, be2 = sigma * pv.b[i][0], pv.b[i][1]
        px = td[0] + be1 * c - be2 * sn
        py = td[1] + be1 * sn + be2 * c
        qx = x + d[i] * e2[0] - px
        qy = y + d[i] * e2[1] - py
        L = ca.sqrt(qx ** 2 + qy ** 2)
        F = pv.k * (l[i] - L)  # axial force, > 0 in compression, eq. (2)
        Fx, Fy = F * qx / L, F * qy / L
        M = d[i] * (e2[0] * Fy - e2[1] * Fx)  # = -d F (qx cos th + qy sin th)/|q|, eq. (13)
        for key, val in zip(out, (F, Fx, Fy, M, qx, qy, d[i], l[i], px, py)):
            out[key].append(val)
    return out


class Model:
    """CasADi functions of one model structure.

    Attributes
    ----------
    rhs : casadi.Function
        ``(s[6], tau, td[3], sigma, p[23]) -> sdot[6]``, eqs. (12)-(13).
    forces : casadi.Function
        ``(s, tau, td, sigma, p) -> F[3]``: axial leg forces [N] of the stance tripod.
    outputs : casadi.Function
        ``(s, tau, td, sigma, p, joints[6]) -> (F[3], Fx[3], Fy[3], M_com[3], M_joint[3],
        d[3], l[3])``; forces in N, moments in N m, d and l in m.  ``joints`` are the
        coxa-femur points of legs 1-3 in body coordinates (mirrored for sigma = -1).
    design : casadi.Function
        ``(tau, p) -> (x, y, xdot, ydot, Fx[3], Fy[3], d[3], l[3])`` on the design path.
    """

    def __init__(self, harmonics, convention):
        self.harmonics, self.convention = harmonics, convention
        s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), ca.SX.sym("p", N_PARAM)
        tau, sigma = ca.SX.sym("tau"), ca.SX.sym("sigma")
        joints = ca.SX.sym("joints", 6)
        legs = _legs(s, tau, td, sigma, p, harmonics, convention)
        pv = P.split(p)
        Fx, Fy, M = sum(legs["Fx"]), sum(legs["Fy"]), sum(legs["M"])
        sdot = ca.vertcat(s[3], s[4], s[5], Fx / pv.m, Fy / pv.m, M / pv.I)
        args, names = [s, tau, td, sigma, p], ["s", "tau", "td", "sigma", "p"]
        self.rhs = ca.Function("rhs", args, [sdot], names, ["sdot"])
        self.forces = ca.Function("forces", args, [ca.vertcat(*legs["F"])], names, ["F"])
        th = s[2]
        mj = []
        for i in range(3):
            # Joint J = r + R(theta) c_i; the force line passes through the hip, so the
            # moment about J is (hip - J) x F.
            ce1, ce2 = sigma * joints[2 * i], joints[2 * i + 1]
            rx = legs["d"][i] * -ca.sin(th) - (ce1 * ca.cos(th) - ce2 * ca.sin(th))
            ry = legs["d"][i] * ca.cos(th) - (ce1 * ca.sin(th) + ce2 * ca.cos(th))
            mj.append(rx * legs["Fy"][i] - ry * legs["Fx"][i])
        self.outputs = ca.Function(
            "outputs", args + [joints],
            [ca.vertcat(*legs[k]) for k in ("F", "Fx", "Fy", "M")] + [ca.vertcat(*mj)]
            + [ca.vertcat(*legs["d"]), ca.vertcat(*legs["l"])],
            names + ["joints"], ["F", "Fx", "Fy", "M_com", "M_joint", "d", "l"])
        xd, yd, vxd, vyd = design_path(tau, pv, harmonics)
        fd = design_forces(tau, pv, harmonics)
        d, l = inputs(tau, pv, harmonics)
        self.design = ca.Function(
            "design", [tau, p],
            [xd, yd, vxd, vyd, ca.vertcat(*[f[0] for f in fd]), ca.vertcat(*[f[1] for f in fd]),
             ca.vertcat(*d), ca.vertcat(*l)],
            ["tau", "p"], ["x", "y", "xdot", "ydot", "Fx", "Fy", "d", "l"])


@functools.lru_cache(maxsize=None)
def _model(harmonics, convention):
    return Model(harmonics, convention)


def model(params: Params) -> Model:
    """The (cached) CasADi model for the structure of ``params``."""
    return _model(*params.structure_key())


def mirror_state(s):
    """Reflection about the inertial y axis: (x, y, th, xd, yd, thd) -> (-x, y, -th, -xd, yd, -thd)."""
    return [-s[0], s[1], -s[2], -s[3], s[4], -s[5]]
