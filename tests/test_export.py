"""Exported schedules replay the gait in a simulator written here, from the files alone.

The replay knows nothing of hexopt's model code: it reads schedules.csv and schedules.json,
interpolates l_i(tau), d_i(tau) per stance with quintic splines (split at the kink of l_i
if a stance passes it), applies F = k (l - |q|) along q with the feet from the file, and
integrates with scipy from the exported initial state.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import make_interp_spline

from hexopt.analysis.gait import solve_gait
from hexopt.results.io import read_schedules
from hexopt.params import Design, Params
from hexopt.app.export import export_gait


def _interpolants(table, stance, kink):
    """Per-leg (l, d) interpolants of one stance, as functions of the stance clock."""
    sel = table["stance"] == stance
    tau = table["tau_s"][sel]
    legs = range(1, 4) if stance > 0 else range(4, 7)
    pieces = [(tau <= kink * (1 + 1e-12)), (tau >= kink * (1 - 1e-12))]
    if tau[-1] <= kink * (1 + 1e-12):
        pieces = pieces[:1]
    out = []
    for i in legs:
        fns = []
        for name in (f"l{i}_m", f"d{i}_m"):
            y = table[name][sel]
            assert np.all(np.isfinite(y)), f"{name} must be set while leg {i} is in stance"
            splines = [make_interp_spline(tau[m], y[m], k=5) for m in pieces]
            fns.append(lambda t, s=splines: s[0](t) if len(s) == 1 or t <= kink else s[1](t))
        out.append(fns)
    return out


def _replay(table, meta):
    """One stride of the model from the files; returns the states at touchdown, mid, end."""
    k, m, I = meta["k_N_per_m"], meta["m_kg"], meta["I_kg_m2"]
    feet = np.asarray(meta["feet_body_m"], float)
    kink = meta["kink_tau_s"]
    s = np.array([meta["initial_state"][c] for c in ("x", "y", "theta", "xdot", "ydot", "thetadot")])
    states, end_forces = [s.copy()], []
    for stance, T in zip((1, -1), meta["stance_durations_s"]):
        legs = _interpolants(table, stance, kink)
        b = feet[:3] if stance > 0 else feet[3:]
        c, sn = np.cos(s[2]), np.sin(s[2])
        p = s[:2] + b @ np.array([[c, sn], [-sn, c]])         # feet fixed at touchdown

        def forces(tau, y):
            e2 = np.array([-np.sin(y[2]), np.cos(y[2])])
            F, M = np.zeros(2), 0.0
            axial = []
            for (lf, df), pi in zip(legs, p):
                d = float(df(tau))
                q = y[:2] + d * e2 - pi
                L = np.linalg.norm(q)
                f = k * (float(lf(tau)) - L)
                Fi = f * q / L
                F += Fi
                M += d * (e2[0] * Fi[1] - e2[1] * Fi[0])
                axial.append(f)
            return F, M, axial

        def rhs(tau, y):
            F, M, _ = forces(tau, y)
            return [y[3], y[4], y[5], F[0] / m, F[1] / m, M / I]

        sol = solve_ivp(rhs, (0.0, T), s, method="DOP853", rtol=1e-12, atol=1e-15)
        s = sol.y[:, -1]
        end_forces.append(forces(T, s)[2])
        states.append(s.copy())
    return states, end_forces


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    gait = solve_gait(Params(), Design(V_des=0.25, f_hz=10.0))
    assert gait.success
    out = tmp_path_factory.mktemp("export")
    paths = export_gait(gait, out)
    return gait, out, paths


def test_files_and_header(exported):
    gait, out, paths = exported
    assert {"csv", "json", "mat"} <= set(paths)
    header = (out / "schedules.csv").read_text().splitlines()[0].split(",")
    assert header[:13] == ["t_s"] + [f"l{i}_m" for i in range(1, 7)] + [f"d{i}_m" for i in range(1, 7)]
    meta = json.loads((out / "schedules.json").read_text())
    for key in ("stride_period_s", "stance_durations_s", "feet_body_m", "k_N_per_m", "m_kg",
                "I_kg_m2", "initial_state", "units"):
        assert key in meta
    assert len(meta["feet_body_m"]) == 6
    # legs 4-6 mirror legs 1-3 about the body axis
    f = np.asarray(meta["feet_body_m"])
    np.testing.assert_allclose(f[3:], f[:3] * [-1, 1])
    from scipy.io import loadmat
    mat = loadmat(out / "schedules.mat")
    table, _ = read_schedules(out)
    np.testing.assert_allclose(mat["l2_m"].ravel(), table["l2_m"], equal_nan=True)


def test_swinging_legs_have_no_input(exported):
    _, out, _ = exported
    table, _ = read_schedules(out)
    left = table["stance"] > 0
    for i in range(1, 4):
        assert np.all(np.isfinite(table[f"l{i}_m"][left])) and np.all(np.isnan(table[f"l{i}_m"][~left]))
        assert np.all(np.isnan(table[f"d{i + 3}_m"][left])) and np.all(np.isfinite(table[f"d{i + 3}_m"][~left]))
    # eq. (3): the right tripod runs the same functions of its own stance clock
    np.testing.assert_allclose(table["l4_m"][~left], table["l1_m"][left], rtol=1e-12)


def test_replay_reproduces_the_periodic_gait(exported):
    gait, out, _ = exported
    table, meta = read_schedules(out)
    states, end_forces = _replay(table, meta)
    s0, s_end = states[0], states[-1]
    scale = np.abs(s0[3:5]).max()
    # velocities and yaw rate return (periodic orbit); yaw returns for a straight gait
    vel_err = np.abs(s_end[3:5] - s0[3:5]).max() / scale
    assert vel_err < 1e-6, vel_err
    assert abs(s_end[5] - s0[5]) < 1e-6 * max(abs(s0[5]), 1.0)
    assert abs(s_end[2] - s0[2]) < 1e-6
    # stride length / period = the exported mean speed
    v = np.hypot(*(s_end[:2] - s0[:2])) / meta["stride_period_s"]
    assert abs(v - meta["mean_speed_mps"]) < 1e-6 * meta["mean_speed_mps"]
    # at each exported liftoff time the lifting leg's force is zero, the others positive
    amp = 0.005
    for forces, leg, first in zip(end_forces, meta["liftoff_legs"], (1, 4)):
        j = leg - first
        assert abs(forces[j]) < 1e-6 * amp
        assert all(fo > 0 for i, fo in enumerate(forces) if i != j)
