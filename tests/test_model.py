"""The model's design path, inputs and parameter checks against the paper's equations.

Every expected value here is written from the paper (eqs. 1, 9, 10, 11 and Table 1), not
taken from hexopt: the tests compare hexopt's CasADi expressions with those formulas.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from hexopt.errors import ParameterError
from hexopt.model.dynamics import mirror_state, model
from hexopt.params import LAYOUT, Design, Params

# Table 1 (legs 1-3; legs 4-6 by A_{i+3,x} = -A_{i,x}, A_{i+3,y} = A_{i,y}).
M, V, OMEGA, K = 0.0025, 0.25, 20 * math.pi, 1.0
AX = np.array([0.0051, -0.0051, 0.0032])
AY = np.array([-0.0049, -0.0040, 0.0049])
CY = np.array([1, 2, 1])
B = np.array([[-0.011, 0.020], [0.013, 0.007], [-0.013, -0.010]])
HALF = math.pi / OMEGA


def eq9(t):
    """Eq. (9) as printed: x = -A_3x sin(Omega t)/(m Omega^2), y = -A_2y sin(2 Omega t)/(4 m Omega^2) + V t."""
    x = -AX[2] / (M * OMEGA ** 2) * np.sin(OMEGA * t)
    y = -AY[1] / (4 * M * OMEGA ** 2) * np.sin(2 * OMEGA * t) + V * t
    xd = -AX[2] / (M * OMEGA) * np.cos(OMEGA * t)
    yd = -AY[1] / (2 * M * OMEGA) * np.cos(2 * OMEGA * t) + V
    return x, y, xd, yd


def eq1(t):
    """Design forces of eq. (1), (3, n) each: F_ix = A_ix sin(Omega t), F_iy = A_iy sin(C_i Omega t)."""
    t = np.atleast_1d(t)
    return AX[:, None] * np.sin(OMEGA * t), AY[:, None] * np.sin(CY[:, None] * OMEGA * t)


def eq10_11(t):
    """d_i and l_i of eqs. (10)-(11) as printed (theta = 0), for 0 < t < pi/Omega; (3, n)."""
    x, y, _, _ = eq9(t)
    ratio = (AY[:, None] * np.sin(CY[:, None] * OMEGA * t)) / (AX[:, None] * np.sin(OMEGA * t))
    d = B[:, 1:2] - y + (x - B[:, 0:1]) * ratio
    qx, qy = x - B[:, 0:1], y + d - B[:, 1:2]
    fx, fy = eq1(t)
    l = np.hypot(qx, qy) + np.hypot(fx, fy) / K
    return d, l


@pytest.fixture(scope="module")
def table1():
    params, design = Params(), Design(V_des=V, f_hz=10.0)
    return params, design, model(params), LAYOUT.pack(params, design)


def design_eval(mdl, p, tau):
    out = mdl.design.map(len(tau))(np.asarray(tau)[None, :], p)
    return [np.asarray(v) for v in out]


def test_design_path_is_eq9(table1):
    _, _, mdl, p = table1
    tau = np.linspace(0, HALF, 101)
    x, y, xd, yd, *_ = design_eval(mdl, p, tau)
    for got, want in zip((x, y, xd, yd), eq9(tau)):
        np.testing.assert_allclose(got.ravel(), want, rtol=0, atol=1e-14 * max(1, np.abs(want).max()))


def test_inputs_reproduce_design_forces_eqs_4_5(table1):
    """Forces from the model at design states equal A sin(C Omega t), both tripods."""
    params, _, mdl, p = table1
    tau = np.linspace(0, HALF, 41)
    fx_want, fy_want = eq1(tau)
    for j, t in enumerate(tau):
        x, y, xd, yd = (float(v) for v in eq9(t))
        s = [x, y, 0.0, xd, yd, 0.0]
        F, Fx, Fy = (np.asarray(v).ravel() for v in mdl.outputs(s, t, [0, 0, 0], 1, p)[:3])
        np.testing.assert_allclose(Fx, fx_want[:, j], rtol=0, atol=1e-13)
        np.testing.assert_allclose(Fy, fy_want[:, j], rtol=0, atol=1e-13)
        np.testing.assert_allclose(F, np.hypot(fx_want[:, j], fy_want[:, j]), rtol=0, atol=1e-13)
        # right tripod on the mirrored design path: A_{i+3,x} = -A_{i,x}, A_{i+3,y} = A_{i,y}
        Fx_r, Fy_r = (np.asarray(v).ravel() for v in
                      mdl.outputs(mirror_state(s), t, [0, 0, 0], -1, p)[1:3])
        np.testing.assert_allclose(Fx_r, -fx_want[:, j], rtol=0, atol=1e-13)
        np.testing.assert_allclose(Fy_r, fy_want[:, j], rtol=0, atol=1e-13)


def test_inputs_are_eqs_10_11(table1):
    """Away from the 0/0 points, d_i and l_i equal eqs. (10)-(11) as printed."""
    _, _, mdl, p = table1
    tau = np.linspace(1e-4, HALF - 1e-4, 57)
    *_, d, l = design_eval(mdl, p, tau)
    d_want, l_want = eq10_11(tau)
    np.testing.assert_allclose(d, d_want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(l, l_want, rtol=0, atol=1e-13)


def test_eq10_limit_at_touchdown_is_continuous(table1):
    """The ratio of eq. (10) is 0/0 at tau = 0; the model uses its limit, so d_i is continuous."""
    _, _, mdl, p = table1
    *_, d0, l0 = design_eval(mdl, p, [0.0])
    *_, d1, l1 = design_eval(mdl, p, [1e-7])
    # |d_i'| is below V + |x'| + |(x - b_e1) (ratio)'| ~ 1 m/s, so 1e-7 s moves d_i < 1e-6 m
    assert np.all(np.isfinite(d0)) and np.all(np.isfinite(l0))
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(l1, l0, rtol=0, atol=1e-6)
    # and the printed eq. (10) tends to the same value
    d_lit, _ = eq10_11(np.array([1e-7]))
    np.testing.assert_allclose(d0, d_lit, rtol=0, atol=1e-6)


def test_fig6_observations(table1, capsys):
    """Sect. 2.3 on Fig. 6: l_1 < l_2 < l_3 on average; front and hind hips move back, the middle forward."""
    _, _, mdl, p = table1
    tau = np.linspace(0, HALF, 2001)
    *_, d, l = design_eval(mdl, p, tau)
    lm = l.mean(axis=1)
    assert lm[0] < lm[1] < lm[2]
    assert np.all(np.diff(d[0]) < 0) and np.all(np.diff(d[2]) < 0)  # front, hind: backward
    assert d[1, -1] > d[1, 0]  # middle: forward over the stance
    d2_range = d[1].max() - d[1].min()
    with capsys.disabled():
        print(f"\nmiddle hip d_2: range {100 * d2_range:.3f} cm, "
              f"touchdown to liftoff {100 * (d[1, -1] - d[1, 0]):.3f} cm")
    # The paper says d_2 "varies by over 3 cm"; eqs. (9)-(10) with Table 1 give 2.94 cm
    # (2.83 cm from touchdown to liftoff).  We assert what the equations give, not 3 cm.
    assert 0.025 < d2_range < 0.030


@pytest.mark.parametrize("name", ["m", "I", "k"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_invalid_params_are_named(name, value):
    with pytest.raises(ParameterError) as err:
        Params(**{name: value})
    assert err.value.name == name
    assert str(err.value).startswith(f"{name} = ")


@pytest.mark.parametrize("value", [0.0, -10.0, float("nan")])
def test_invalid_frequency_is_named(value):
    with pytest.raises(ParameterError) as err:
        Design(V_des=0.25, f_hz=value)
    assert err.value.name == "f_hz"
    assert str(err.value).startswith("f_hz = ")


@pytest.mark.parametrize("where", ["params", "design"])
def test_nan_in_feet_is_named(where):
    feet = [list(b) for b in B]
    feet[1][0] = float("nan")
    with pytest.raises(ParameterError) as err:
        Params(feet=feet) if where == "params" else Design(V_des=0.25, feet=feet)
    assert err.value.name == "feet"
    assert str(err.value).startswith("feet = ")


def stance_impulse_y(amplitudes, harmonics):
    """Fore-aft impulse of one design stance, by quadrature [N s]."""
    f = lambda t: sum(ay * math.sin(cy * OMEGA * t) for (_, ay), (_, cy) in zip(amplitudes, harmonics))
    return quad(f, 0, HALF, epsabs=1e-16)[0]


def test_unbalanced_fore_aft_impulse_is_rejected():
    amps = ((0.0051, -0.0030), (-0.0051, -0.0040), (0.0032, 0.0049))  # A_1y changed
    harm = ((1, 1), (1, 2), (1, 1))
    assert abs(stance_impulse_y(amps, harm)) > 1e-6  # really no periodic forward speed
    with pytest.raises(ParameterError) as err:
        Params(amplitudes=amps)
    assert err.value.name == "amplitudes"
    assert "impulse" in str(err.value)


def test_balanced_patterns_are_accepted():
    amps = ((0.0051, -0.0030), (-0.0051, -0.0040), (0.0032, 0.0030))
    harm = ((1, 1), (1, 2), (1, 1))
    assert abs(stance_impulse_y(amps, harm)) < 1e-15
    Params(amplitudes=amps)
    up = Params.upright()  # all fore-aft forces sin(2 Omega t): impulse zero
    assert abs(stance_impulse_y(up.amplitudes, up.harmonics)) < 1e-15
