"""Design COM path (eq. 9, generalised) and the actuation inputs d_i, l_i (eqs. 10-11).

Everything here is a CasADi expression in the stance clock ``tau`` (time since touchdown,
[s]) and the parameter vector ``p`` of :func:`hexopt.params.parameter_vector`, so the
same definition serves symbolic derivatives and fast numeric evaluation.  Yaw is neglected
in the derivation (theta = 0), as in Sect. 2.3 of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class P:
    """Named views of the parameter vector ``p`` (length 23, see ``parameter_vector``)."""

    V: object
    Om: object
    m: object
    I: object
    k: object
    b: tuple    # 3 (e1, e2) foot points of legs 1-3 [m]
    A: tuple    # 3 (A_x, A_y) amplitudes of legs 1-3 [N]
    dshift: tuple
    dshift_l: tuple

    @classmethod
    def split(cls, p):
        b = tuple((p[5 + 2 * i], p[6 + 2 * i]) for i in range(3))
        A = tuple((p[11 + 2 * i], p[12 + 2 * i]) for i in range(3))
        return cls(p[0], p[1], p[2], p[3], p[4], b, A,
                   tuple(p[17 + i] for i in range(3)), tuple(p[20 + i] for i in range(3)))


def _chebyshev_u(n, c):
    """U_{n-1}(c), so that sin(n phi) / sin(phi) = U_{n-1}(cos phi) with no 0/0."""
    u_prev, u = 0.0, 1.0
    for _ in range(n - 1):
        u_prev, u = u, 2 * c * u - u_prev
    return u


def design_path(tau, pv: P, harmonics):
    """COM path r(tau) = (x, y) [m] and velocity of the left stance, eq. (9) generalised.

    Newton's law m r'' = sum_i A_i sin(C_i Omega tau) integrated twice, with r(0) = 0,
    a periodic lateral motion (mean lateral velocity zero over the stride, so
    xdot(0) = -J_x / 2m with J_x the lateral stance impulse) and mean forward speed V_des.
    For Table 1 this is exactly eq. (9).
    """
    Om, m = pv.Om, pv.m
    x = y = xd = yd = 0
    cx_lin = 0  # drift of x needed when even harmonics carry lateral force
    for (ax, ay), (cx, cy) in zip(pv.A, harmonics):
        x += -ax / (m * (cx * Om) ** 2) * ca.sin(cx * Om * tau)
        xd += -ax / (m * cx * Om) * ca.cos(cx * Om * tau)
        y += -ay / (m * (cy * Om) ** 2) * ca.sin(cy * Om * tau)
        yd += -ay / (m * cy * Om) * ca.cos(cy * Om * tau)
        if cx % 2 == 0:
            cx_lin += ax / (m * cx * Om)
    return x + cx_lin * tau, y + pv.V * tau, xd + cx_lin, yd + pv.V


def design_forces(tau, pv: P, harmonics):
    """Design foot forces (F_x, F_y) of legs 1-3 [N], eq. (1)."""
    return [(ax * ca.sin(cx * pv.Om * tau), ay * ca.sin(cy * pv.Om * tau))
            for (ax, ay), (cx, cy) in zip(pv.A, harmonics)]


def inputs(tau, pv: P, harmonics):
    """Hip positions d_i(tau) [m] and rest lengths l_i(tau) [m] of legs 1-3, eqs. (10)-(11).

    The ratio F_y / F_x of eq. (10) is written as (A_y/A_x) U(cos C_x Omega tau), its
    analytic form, so it is exact at tau = 0 and tau = pi/Omega where both forces vanish.
    The force magnitude of eq. (11) is |sin(C_x Omega tau)| sqrt(A_x^2 + A_y^2 R^2): the
    kink of eq. (11) at tau = pi/Omega sits in the |sin| alone.  The same functions serve
    the right tripod, eq. (3).
    """
    x, y, _, _ = design_path(tau, pv, harmonics)
    d, l = [], []
    for i, ((ax, ay), (cx, cy), (be1, be2)) in enumerate(zip(pv.A, harmonics, pv.b)):
        ratio = _chebyshev_u(cy // cx, ca.cos(cx * pv.Om * tau))  # sin(cy w t)/sin(cx w t)
        d0 = be2 - y + (x - be1) * (ay / ax) * ratio
        qx, qy = x - be1, y + d0 + pv.dshift_l[i] - be2
        fmag = ca.fabs(ca.sin(cx * pv.Om * tau)) * ca.sqrt(ax ** 2 + (ay * ratio) ** 2)
        d.append(d0 + pv.dshift[i])
        l.append(ca.sqrt(qx ** 2 + qy ** 2) + fmag / pv.k)
    return d, l
