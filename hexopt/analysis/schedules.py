"""The actuation schedules l_i(t), d_i(t) of a gait, with what another simulator needs to replay it.

One stride from the left-tripod touchdown: the left stance (legs 1-3 active, tau = t) then
the right stance (legs 4-6, tau = t - T_L).  Each active leg follows the inputs of
eqs. (10)-(11) in its stance clock tau (the right tripod uses the same functions, eq. (3));
a swinging leg has no input (NaN).  The stance boundary t = T_L appears twice, once as the
last row of the left stance and once as the first row of the right one (column ``stance``
tells them apart), so each stance can be interpolated on its own.  If a stance outlasts
pi/Omega, where l_i has a kink (eq. 11), a sample sits exactly there and ``kink_tau_s`` in
the metadata says where to split an interpolant.
"""

from __future__ import annotations

import math

import numpy as np

from hexopt.model.dynamics import model
from hexopt.params import mirror_feet


def stance_samples(T, kink_tau, n):
    """``n`` stance times on [0, T] [s]; the kink time is one of them when 0 < kink < T."""
    if T <= kink_tau * (1 + 1e-12):
        return np.linspace(0.0, T, n)
    n1 = max(2, int(round(n * kink_tau / T)))
    return np.concatenate([np.linspace(0.0, kink_tau, n1), np.linspace(kink_tau, T, n - n1 + 1)[1:]])


def stride_table(stances) -> dict:
    """The schedule table (columns of :func:`schedules`) of one stride from its stances.

    Parameters
    ----------
    stances : sequence of (t0, sigma, tau, d, l)
        Per stance, left then right: its touchdown time ``t0`` [s], ``sigma`` (+1 left,
        -1 right), the stance clock samples ``tau`` (n,) [s], and the active tripod's hip
        positions ``d`` and rest lengths ``l``, (3, n) [m] each (legs 1-3 or 4-6).

    Returns
    -------
    dict of ndarray
        ``t_s``, ``stance``, ``tau_s``, ``l1_m`` .. ``l6_m``, ``d1_m`` .. ``d6_m``; NaN for
        the swinging legs.
    """
    cols = {c: [] for c in ["t_s", "stance", "tau_s"] + [f"l{i}_m" for i in range(1, 7)]
            + [f"d{i}_m" for i in range(1, 7)]}
    for t0, sigma, tau, d, l in stances:
        nan = np.full(tau.size, np.nan)
        active = range(1, 4) if sigma > 0 else range(4, 7)
        cols["t_s"].append(t0 + tau)
        cols["stance"].append(np.full(tau.size, float(sigma)))
        cols["tau_s"].append(tau)
        for i in range(1, 7):
            j = (i - 1) % 3
            cols[f"l{i}_m"].append(l[j] if i in active else nan)
            cols[f"d{i}_m"].append(d[j] if i in active else nan)
    return {k: np.concatenate(v) for k, v in cols.items()}


def schedules(gait, samples_per_stance: int = 100):
    """Input schedules of one stride of ``gait`` and the metadata to replay it.

    Parameters
    ----------
    gait : Gait
        A found gait (``gait.success``).
    samples_per_stance : int
        Rows per stance (>= 4).

    Returns
    -------
    table : dict of ndarray, each shape (2 * samples_per_stance,)
        ``t_s`` (time since left touchdown [s]), ``l1_m`` .. ``l6_m`` (unstressed leg lengths
        [m]), ``d1_m`` .. ``d6_m`` (hip positions along e2 [m]), NaN while a leg swings;
        ``stance`` (+1 left, -1 right) and ``tau_s`` (stance clock [s]).
    metadata : dict
        ``stride_period_s``, ``stance_durations_s``, ``touchdown_times_s``, ``feet_body_m``
        (six [e1, e2] pairs, legs 1-6), ``k_N_per_m``, ``m_kg``, ``I_kg_m2``,
        ``initial_state`` (x, y, theta, xdot, ydot, thetadot at left touchdown),
        ``kink_tau_s``, ``liftoff_legs``, the gait's ``V_des``, ``f_hz``, ``mean_speed_mps``
        and ``fixed_point``, ``units`` and ``model`` (the equations to replay with).
    """
    if not gait.success:
        raise ValueError(f"no gait to export at V_des = {gait.design.V_des}: {gait.message}")
    if int(samples_per_stance) != samples_per_stance or samples_per_stance < 4:
        raise ValueError(f"samples_per_stance = {samples_per_stance!r}: a whole number >= 4")
    params, design = gait.params, gait.design
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    fn = mdl.design
    kink = math.pi / design.omega
    T_L, T_R = (float(t) for t in gait.stance_durations)
    parts = []
    for t0, T, sigma in ((0.0, T_L, 1), (T_L, T_R, -1)):
        tau = stance_samples(T, kink, samples_per_stance)
        out = fn.map(tau.size)(tau[None, :], p)
        parts.append((t0, sigma, tau, np.asarray(out[6]), np.asarray(out[7])))
    table = stride_table(parts)
    feet = design.feet_of(params)
    s0 = gait.touchdown_state()
    metadata = {
        "stride_period_s": T_L + T_R,
        "stance_durations_s": [T_L, T_R],
        "touchdown_times_s": [0.0, T_L],
        "liftoff_legs": list(gait.liftoff_legs),
        "feet_body_m": [list(b) for b in feet + mirror_feet(feet)],
        "k_N_per_m": params.k, "m_kg": params.m, "I_kg_m2": params.I,
        "initial_state": dict(zip(("x", "y", "theta", "xdot", "ydot", "thetadot"), map(float, s0))),
        "kink_tau_s": kink,
        "V_des": design.V_des, "f_hz": design.f_hz, "mean_speed_mps": gait.mean_speed,
        "fixed_point": dict(zip(("v", "delta", "theta", "omega"), map(float, gait.fixed_point))),
        "feet_convention": params.feet_convention,
        "samples_per_stance": int(samples_per_stance),
        "units": {"t_s": "s", "tau_s": "s", "stance": "+1 left tripod (legs 1-3), -1 right (4-6)",
                  "l": "m", "d": "m", "feet_body_m": "m (e1 lateral right, e2 forward)",
                  "k_N_per_m": "N/m", "m_kg": "kg", "I_kg_m2": "kg m^2",
                  "initial_state": "m, m, rad, m/s, m/s, rad/s", "kink_tau_s": "s"},
        "model": ("Stance of tripod legs i: " + (
                  "feet fixed in space at touchdown, p_i = r(t_td) + R(theta(t_td)) b_i"
                  if params.feet_convention == "physical" else
                  "feet as printed in eq. (7), p_i = r(t_td) + R(theta(t)) b_i (turning with "
                  "the body)") + "; hip at "
                  "r + d_i e2, e2 = (-sin theta, cos theta); q_i = r + d_i e2 - p_i; axial force "
                  "F_i = k (l_i - |q_i|) q_i/|q_i| on the body; m r'' = sum F_i; "
                  "I theta'' = sum (d_i e2) x F_i.  A stance ends when the first force of its "
                  "tripod returns to zero (stance_durations_s); the other tripod then touches "
                  "down with its feet at b_i in the body frame at that instant."),
    }
    return table, metadata
