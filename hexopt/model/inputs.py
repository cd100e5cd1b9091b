"""Design COM path (eq. 9, generalised) and the actuation inputs d_i, l_i (eqs. 10-11).

Everything here is a CasADi expression in the stance clock ``tau`` (time since touchdown,
[s]) and the parameters, read by name from a :class:`~hexopt.params.ParamView` of the
parameter vector ``p`` (``pv = layout.view(p)``: ``V_des``, ``f_hz``, ``m_kg``,
``k_N_per_m``, ``feet``, ``amplitudes``, ``d_shift``, ``d_shift_l``; see
:data:`hexopt.params.LAYOUT`), so the same definition serves symbolic derivatives and fast
numeric evaluation.  Yaw is neglected in the derivation (theta = 0), as in Sect. 2.3 of
the paper.
"""

from __future__ import annotations

import casadi as ca

from hexopt.params import ParamView


def omega(pv: ParamView):
    """Stride angular frequency Omega = 2 pi f [rad/s] from the view's ``f_hz`` [Hz]."""
    return 2 * ca.pi * pv.f_hz


def _chebyshev_u(n, c):
    """U_{n-1}(c), so that sin(n phi) / sin(phi) = U_{n-1}(cos phi) with no 0/0."""
    u_prev, u = 0.0, 1.0
    for _ in range(n - 1):
        u_prev, u = u, 2 * c * u - u_prev
    return u


def design_path(tau, pv: ParamView, harmonics):
    """COM path r(tau) = (x, y) [m] and velocity of the left stance, eq. (9) generalised.

    Newton's law m r'' = sum_i A_i sin(C_i Omega tau) integrated twice, with r(0) = 0,
    a periodic lateral motion (mean lateral velocity zero over the stride, so
    xdot(0) = -J_x / 2m with J_x the lateral stance impulse) and mean forward speed V_des.
    For Table 1 this is exactly eq. (9).
    """
    Om, m = omega(pv), pv.m_kg
    x = y = xd = yd = 0
    cx_lin = 0  # drift of x needed when even harmonics carry lateral force
    for (ax, ay), (cx, cy) in zip(pv.amplitudes, harmonics):
        x += -ax / (m * (cx * Om) ** 2) * ca.sin(cx * Om * tau)
        xd += -ax / (m * cx * Om) * ca.cos(cx * Om * tau)
        y += -ay / (m * (cy * Om) ** 2) * ca.sin(cy * Om * tau)
        yd += -ay / (m * cy * Om) * ca.cos(cy * Om * tau)
        if cx % 2 == 0:
            cx_lin += ax / (m * cx * Om)
    V = pv.V_des
    return x + cx_lin * tau, y + V * tau, xd + cx_lin, yd + V


def design_forces(tau, pv: ParamView, harmonics):
    """Design foot forces (F_x, F_y) of legs 1-3 [N], eq. (1)."""
    Om = omega(pv)
    return [(ax * ca.sin(cx * Om * tau), ay * ca.sin(cy * Om * tau))
            for (ax, ay), (cx, cy) in zip(pv.amplitudes, harmonics)]


def inputs(tau, pv: ParamView, harmonics):
    """Hip positions d_i(tau) [m] and rest lengths l_i(tau) [m] of legs 1-3, eqs. (10)-(11).

    The ratio F_y / F_x of eq. (10) is written as (A_y/A_x) U(cos C_x Omega tau), its
    analytic form, so it is exact at tau = 0 and tau = pi/Omega where both forces vanish.
    The force magnitude of eq. (11) is |sin(C_x Omega tau)| sqrt(A_x^2 + A_y^2 R^2): the
    kink of eq. (11) at tau = pi/Omega sits in the |sin| alone.  The same functions serve
    the right tripod, eq. (3).
    """
    x, y, _, _ = design_path(tau, pv, harmonics)
    Om, k, shift, shift_l = omega(pv), pv.k_N_per_m, pv.d_shift, pv.d_shift_l
    d, l = [], []
    for i, ((ax, ay), (cx, cy), (be1, be2)) in enumerate(zip(pv.amplitudes, harmonics, pv.feet)):
        ratio = _chebyshev_u(cy // cx, ca.cos(cx * Om * tau))  # sin(cy w t)/sin(cx w t)
        d0 = be2 - y + (x - be1) * (ay / ax) * ratio
        qx, qy = x - be1, y + d0 + shift_l[i] - be2
        fmag = ca.fabs(ca.sin(cx * Om * tau)) * ca.sqrt(ax ** 2 + (ay * ratio) ** 2)
        d.append(d0 + shift[i])
        l.append(ca.sqrt(qx ** 2 + qy ** 2) + fmag / k)
    return d, l
