"""The optimal l_i(t), d_i(t) schedules in the export contract of ``hexopt export``.

Same columns and metadata as :func:`hexopt.analysis.schedules.schedules` (docs/design.md,
Contracts, Schedules): one stride from the left touchdown, each stance sampled on its own,
NaN while a leg swings, plus the feet, k, m, I and the touchdown state needed to replay
the gait.  The samples come from the actuation model's inputs at the optimal parameter
vector (paper's inputs plus the B-spline corrections), so any cubic interpolation of them
replays the schedule (they are C2 on the stance).
"""

from __future__ import annotations

import math

import numpy as np

from hexopt.analysis.schedules import stride_table
from hexopt.params import mirror_feet
from hexopt.results.io import write_schedules
from hexopt.sim.simulator import state_to_section


def optimal_schedules(anlp, x, samples_per_stance: int = 101):
    """``(table, metadata)`` of the schedules at solution ``x`` of an :class:`ActuationNLP`."""
    mdl, params, nlp = anlp.mdl, anlp.params, anlp.nlp
    p = anlp.p_at(x)
    pv = mdl.layout.view(p)
    m = anlp.measures(x)
    s0 = np.asarray(m["touchdown_state"], float)
    Ts = list(m["stance_durations_s"])
    if nlp.formulation == "symmetric":
        Ts = Ts * 2
    T_L, T_R = Ts
    parts = []
    for t0, T, sigma in ((0.0, T_L, 1), (T_L, T_R, -1)):
        tau = np.linspace(0.0, T, samples_per_stance)
        d, l, _, _ = (np.asarray(v) for v in mdl.actuation.map(tau.size)(tau[None, :], sigma, p))
        parts.append((t0, sigma, tau, d, l))
    table = stride_table(parts)
    feet = tuple((float(a), float(b)) for a, b in pv.feet)
    f_hz = float(pv.f_hz)
    lift = anlp.lift + 1
    meta = {
        "stride_period_s": T_L + T_R,
        "stance_durations_s": [T_L, T_R],
        "touchdown_times_s": [0.0, T_L],
        "liftoff_legs": [lift, lift + 3],
        "feet_body_m": [list(b) for b in feet + mirror_feet(feet)],
        "k_N_per_m": params.k, "m_kg": params.m, "I_kg_m2": params.I,
        "initial_state": dict(zip(("x", "y", "theta", "xdot", "ydot", "thetadot"),
                                  map(float, s0))),
        "kink_tau_s": math.pi / (2 * math.pi * f_hz),
        "V_des": anlp.design.V_des, "f_hz": f_hz, "mean_speed_mps": m["mean_speed"],
        "fixed_point": dict(zip(("v", "delta", "theta", "omega"),
                                map(float, state_to_section(s0)))),
        "spectral_radius_nlp": m.get("spectral_radius"),
        "eigenvalue_moduli_nlp": m.get("eigenvalue_moduli"),
        "joints_body_m": [list(map(float, c)) for c in pv.joints],
        "design_pattern": {"amplitudes_N": [list(map(float, a)) for a in pv.amplitudes],
                           "harmonics": [list(h) for h in params.harmonics], "f_hz": f_hz,
                           "meaning": "the measured force pattern F = A sin(C Omega tau) of "
                                      "legs 1-3 (A_x sign-flipped for legs 4-6), Table 1"},
        "feet_convention": params.feet_convention,
        "samples_per_stance": int(samples_per_stance),
        "actuation": {"n_basis": anlp.spec.n_basis, "independent": anlp.spec.independent,
                      "knots": "clamped cubic B-spline, uniform knots on tau in [0, pi/Omega]"},
        "units": {"t_s": "s", "tau_s": "s", "stance": "+1 left tripod (legs 1-3), -1 right (4-6)",
                  "l": "m", "d": "m", "feet_body_m": "m (e1 lateral right, e2 forward)",
                  "k_N_per_m": "N/m", "m_kg": "kg", "I_kg_m2": "kg m^2",
                  "initial_state": "m, m, rad, m/s, m/s, rad/s", "kink_tau_s": "s"},
        "model": ("Stance of tripod legs i: feet fixed in space at touchdown, p_i = r(t_td) + "
                  "R(theta(t_td)) b_i; hip at r + d_i e2, e2 = (-sin theta, cos theta); "
                  "q_i = r + d_i e2 - p_i; axial force F_i = k (l_i - |q_i|) q_i/|q_i| on the "
                  "body; m r'' = sum F_i; I theta'' = sum (d_i e2) x F_i.  A stance ends when "
                  "the first force of its tripod returns to zero; the other tripod then "
                  "touches down with its feet at b_i in the body frame at that instant.  "
                  "l_i, d_i: the columns, in each stance's clock tau_s."),
    }
    return table, meta


def export_optimum(anlp, x, out_dir, samples_per_stance: int = 101) -> dict:
    """Write ``schedules.csv/json/mat`` of the optimum to ``out_dir``; the paths by kind."""
    table, meta = optimal_schedules(anlp, x, samples_per_stance)
    return write_schedules(out_dir, table, meta)
