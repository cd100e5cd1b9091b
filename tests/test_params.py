"""The named parameter layout, and a model with a parameter added in this file alone.

Expected values are written here from the paper (Table 1, eqs. 2, 12-13) or follow from
the layout's definition (names, order, mirroring); none is read back from hexopt.
"""

import math

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.gait import solve_gait
from hexopt.errors import ParameterError
from hexopt.model.dynamics import Model, model
from hexopt.params import LAYOUT, Design, Parameter, ParamLayout, Params
from hexopt.sim.simulator import Simulator, section_to_state, state_to_section

#: The entries of p in order, with their units, as the layout is specified.
ENTRIES = (
    [("V_des", "m/s"), ("f_hz", "Hz"), ("m_kg", "kg"), ("I_kg_m2", "kg m^2"), ("k_N_per_m", "N/m")]
    + [(f"b{i}_e{j}", "m") for i in (1, 2, 3) for j in (1, 2)]
    + [(f"A{i}_{c}", "N") for i in (1, 2, 3) for c in ("x", "y")]
    + [(f"d_shift{i}", "m") for i in (1, 2, 3)]
    + [(f"d_shift_l{i}", "m") for i in (1, 2, 3)]
    + [(f"c{i}_e{j}", "m") for i in (1, 2, 3) for j in (1, 2)])


# --- the layout -------------------------------------------------------------------------

def test_names_and_units_of_the_entries():
    assert LAYOUT.names == tuple(name for name, _ in ENTRIES)
    assert LAYOUT.size == len(ENTRIES) == 29
    for name, unit in ENTRIES:
        assert LAYOUT.unit(name) == unit
    assert LAYOUT.slice("feet") == slice(5, 11)
    assert LAYOUT.indices(["V_des", "A2_y", "d_shift_l3"]) == [0, 14, 22]
    with pytest.raises(KeyError):
        LAYOUT.slice("Omega")


def test_no_module_uses_the_raw_vector():
    """The 23-entry vector and its index helpers are gone from the package."""
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "hexopt"
    old = re.compile(r"parameter_vector|N_PARAM|P\.split\(|\bp\[[0-9]")
    hits = [f"{path.relative_to(root)}:{n}" for path in sorted(root.rglob("*.py"))
            for n, line in enumerate(path.read_text().splitlines(), 1) if old.search(line)]
    assert hits == []


def test_pack_is_table_1():
    """Pack at the preferred speed, entry by entry, against Table 1 of the paper."""
    p = LAYOUT.entry_values(LAYOUT.pack(Params(), Design(0.25, 10)))
    table1 = {"V_des": 0.25, "f_hz": 10.0, "m_kg": 0.0025, "I_kg_m2": 2.04e-7, "k_N_per_m": 1.0,
              "b1_e1": -0.011, "b1_e2": 0.020, "b2_e1": 0.013, "b2_e2": 0.007,
              "b3_e1": -0.013, "b3_e2": -0.010,
              "A1_x": 0.0051, "A1_y": -0.0049, "A2_x": -0.0051, "A2_y": -0.0040,
              "A3_x": 0.0032, "A3_y": 0.0049}
    table1.update({f"d_shift{i}": 0.0 for i in (1, 2, 3)})
    table1.update({f"d_shift_l{i}": 0.0 for i in (1, 2, 3)})
    for name, want in table1.items():
        assert p[name] == want, name
    # the joints are not in Table 1: they are Params.joints, read into p
    joints = Params(joints=((0.1, 0.2), (0.3, 0.4), (0.5, 0.6)))
    q = LAYOUT.entry_values(LAYOUT.pack(joints, Design(0.25)))
    assert [q[f"c{i}_e{j}"] for i in (1, 2, 3) for j in (1, 2)] == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]


def test_pack_reads_design_and_overrides():
    d = Design(0.3, 12.5, feet=((0.0, 0.01), (0.02, 0.03), (0.04, 0.05)),
               d_shift=(0.001, 0.002, 0.003), l_follows_shift=False)
    p = LAYOUT.view(LAYOUT.pack(Params(), d))
    assert (p.V_des, p.f_hz) == (0.3, 12.5)
    assert p.feet == ((0.0, 0.01), (0.02, 0.03), (0.04, 0.05))
    assert p.d_shift == (0.001, 0.002, 0.003) and p.d_shift_l == (0.0, 0.0, 0.0)
    q = LAYOUT.view(LAYOUT.pack(Params(), d, f_hz=7.0, A2_y=-0.1))
    assert q.f_hz == 7.0 and q.amplitudes[1] == (-0.0051, -0.1)


def test_pack_unpack_round_trip():
    rng = np.random.default_rng(1)
    p = rng.normal(size=LAYOUT.size)
    parts = LAYOUT.unpack(p)
    assert parts["feet"].shape == (3, 2) and parts["d_shift"].shape == (3,)
    assert isinstance(parts["f_hz"], float)
    again = LAYOUT.pack(Params(), Design(0.25), **parts)
    np.testing.assert_array_equal(again, p)
    with pytest.raises(ValueError):
        LAYOUT.unpack(p[:-1])


def test_view_of_a_symbolic_p():
    p = LAYOUT.sym("p")
    pv = LAYOUT.view(p)
    assert p.shape == (29, 1)
    assert ca.is_equal(pv.f_hz, p[1]) and ca.is_equal(pv.k_N_per_m, p[4])
    assert ca.is_equal(pv.feet[1][0], p[7]) and ca.is_equal(pv.amplitudes[2][1], p[16])
    assert ca.is_equal(pv.joints[2][1], p[28])
    pm = LAYOUT.sym("p", "MX")
    assert pm.is_symbolic() and pm.shape == (29, 1)
    with pytest.raises(AttributeError):
        pv.Omega


def test_tripod_mirroring():
    """Legs 4-6: feet e1, A_x and joint e1 change sign (b_{i+3} = (-b_e1, b_e2),
    A_{i+3,x} = -A_{i,x}); nothing else does."""
    rng = np.random.default_rng(2)
    p = rng.uniform(0.5, 1.5, LAYOUT.size)
    left, right = LAYOUT.view(p), LAYOUT.view(p).tripod(-1)
    flipped = {f"b{i}_e1" for i in (1, 2, 3)} | {f"A{i}_x" for i in (1, 2, 3)} \
        | {f"c{i}_e1" for i in (1, 2, 3)}
    flat = {}
    for q in LAYOUT.parameters:
        vals = np.ravel(getattr(right, q.name))
        flat.update(zip(q.entries, vals))
    for k, name in enumerate(LAYOUT.names):
        assert flat[name] == (-p[k] if name in flipped else p[k]), name
    assert left.tripod(1) is left
    # symbolic sigma multiplies the mirrored entries only
    sigma = ca.SX.sym("sigma")
    ps = LAYOUT.sym("p")
    tri = LAYOUT.view(ps).tripod(sigma)
    assert ca.is_equal(tri.feet[0][1], ps[6]) and ca.depends_on(tri.feet[0][0], sigma)


def test_bounds():
    lo, hi = LAYOUT.bounds()
    assert lo.shape == hi.shape == (29,)
    positive = {"f_hz", "m_kg", "I_kg_m2", "k_N_per_m"}
    for k, name in enumerate(LAYOUT.names):
        assert lo[k] == (0.0 if name in positive else -math.inf), name
        assert hi[k] == math.inf


def test_with_parameter_and_duplicates():
    stiff = Parameter("k2_N_per_m", "N/m", "a second stiffness per leg", shape=(3,),
                      entry="k2_{0}", default=(1.0, 2.0, 3.0))
    lay = LAYOUT.with_parameter(stiff)
    assert lay.size == LAYOUT.size + 3 and LAYOUT.size == 29   # LAYOUT itself unchanged
    assert lay.names[:29] == LAYOUT.names and lay.names[29:] == ("k2_1", "k2_2", "k2_3")
    assert lay.slice("k2_N_per_m") == slice(29, 32) and lay != LAYOUT
    np.testing.assert_array_equal(lay.pack(Params(), Design(0.25))[29:], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="duplicate parameter"):
        lay.with_parameter(stiff)
    with pytest.raises(ValueError, match="duplicate entry"):
        LAYOUT.with_parameter(Parameter("extra", "m", "clashes with an entry", shape=(3,),
                                        entry="d_shift{0}"))
    with pytest.raises(ValueError, match="duplicate parameter"):
        ParamLayout([Parameter("a", "m", ""), Parameter("a", "m", "")])


def test_params_values_fill_added_parameters():
    lay = LAYOUT.with_parameter(Parameter("c_N_s_per_m", "N s/m", "damping", default=0.5))
    assert lay.pack(Params(), Design(0.25))[-1] == 0.5                        # the default
    assert lay.pack(Params(values={"c_N_s_per_m": 0.125}), Design(0.25))[-1] == 0.125
    assert Params(values={"c_N_s_per_m": 0.125}) == Params(values=(("c_N_s_per_m", 0.125),))
    hash(Params(values={"c_N_s_per_m": 0.125}))
    with pytest.raises(ParameterError, match="layout"):
        LAYOUT.pack(Params(values={"c_N_s_per_m": 0.125}), Design(0.25))     # not in LAYOUT
    with pytest.raises(ParameterError, match="field"):
        lay.pack(Params(values={"k_N_per_m": 2.0}), Design(0.25))           # Params.k sets it
    with pytest.raises(ParameterError):
        Params(values={"c_N_s_per_m": float("nan")})


# --- the right-hand side is eqs. (12)-(13) ----------------------------------------------

def rhs_eq12_13(s, tau, td, sigma, params, design, d, l):
    """Eqs. (12)-(13) in numpy: each leg a linear spring F = k (l - L) between the hip
    H = r + d e2 and the foot, fixed at touchdown (``physical``) or turning with the body
    about the touchdown COM (``printed``)."""
    x, y, th = s[:3]
    e2 = np.array([-math.sin(th), math.cos(th)])
    th_f = td[2] if params.feet_convention == "physical" else th
    R = np.array([[math.cos(th_f), -math.sin(th_f)], [math.sin(th_f), math.cos(th_f)]])
    force, moment = np.zeros(2), 0.0
    for (b1, b2), di, li in zip(design.feet_of(params), d, l):
        foot = np.asarray(td[:2]) + R @ np.array([sigma * b1, b2])
        q = np.array([x, y]) + di * e2 - foot
        L = np.linalg.norm(q)
        F = params.k * (li - L) * q / L
        force += F
        moment += di * (e2[0] * F[1] - e2[1] * F[0])   # (d e2) x F
    return np.r_[s[3:], force / params.m, moment / params.I]


@pytest.mark.parametrize("seed", range(12))
def test_rhs_of_the_standard_model_is_eqs_12_13(seed):
    """At random states, stance times, anchors, tripods, feet readings and postures."""
    rng = np.random.default_rng(seed)
    state, td = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 3)
    tau, sigma = rng.uniform(0.0, 0.09), (1, -1)[seed % 2]
    printed, upright = bool(seed // 2 % 2), bool(seed // 4 % 2)
    params = (Params.upright if upright else Params)(
        feet_convention="printed" if printed else "physical")
    design = Design(0.3, 11.0, d_shift=(0.001, -0.002, 0.0005))
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    s = np.array(state) * [0.003, 0.003, 0.2, 0.3, 0.5, 2.0]
    td = np.array(td) * [0.003, 0.003, 0.2]
    # d_i, l_i from the model's inputs (eqs. 10-11, checked in test_model.py)
    out = mdl.design(tau, p)
    d, l = np.asarray(out[6]).ravel(), np.asarray(out[7]).ravel()
    got = np.asarray(mdl.rhs(s, tau, td, sigma, p)).ravel()
    want = rhs_eq12_13(s, tau, td, sigma, params, design, d, l)
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12 * np.abs(want[3:]).max())


@pytest.mark.parametrize("sigma", [1, -1])
def test_joint_moments_take_the_joints_from_p(sigma):
    """M_joint = (H - J) x F with the hip H = r + d e2 and the joint J = r + R(theta) c,
    c the ``joints`` entries of p (mirrored for the right tripod)."""
    params = Params(joints=((-0.003, 0.009), (0.005, 0.001), (-0.002, -0.006)))
    mdl = model(params)
    p = mdl.layout.pack(params, Design(0.25, 10.0))
    s, tau, td = np.array([0.001, 0.003, 0.04, -0.01, 0.26, 0.3]), 0.02, np.zeros(3)
    F, Fx, Fy, _, Mj, d, _ = (np.asarray(v).ravel() for v in mdl.outputs(s, tau, td, sigma, p))
    th = s[2]
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    e2 = np.array([-math.sin(th), math.cos(th)])
    for i, (c1, c2) in enumerate(params.joints):
        arm = d[i] * e2 - R @ np.array([sigma * c1, c2])
        assert Mj[i] == pytest.approx(arm[0] * Fy[i] - arm[1] * Fx[i], rel=1e-12, abs=1e-18)
    # other joints in p move M_joint only
    other = mdl.outputs(s, tau, td, sigma, LAYOUT.pack(Params(), Design(0.25, 10.0)))
    np.testing.assert_array_equal(np.asarray(other[0]).ravel(), F)
    assert np.all(np.asarray(other[4]).ravel() != Mj)


# --- a parameter added in this file alone -------------------------------------------------

#: A second, cubic stiffness of the leg spring (a hardening leg): the axial force is
#: F = k delta + k3 delta^3 with the compression delta = l - L [m], still zero at
#: touchdown (delta = 0 there on the design path) and at liftoff.
HARDENING = Parameter("k3_N_per_m3", "N/m^3", "cubic stiffness of each leg spring",
                      default=0.0, lower=0.0)
K3 = 1e3  # N/m^3: with delta up to ~7 mm, k3 delta^3 is up to ~5 % of the peak force


def hardening_leg(pv, leg):
    delta = leg.l - leg.L
    return pv.k_N_per_m * delta + pv.k3_N_per_m3 * delta ** 3


@pytest.fixture(scope="module")
def hard_model():
    P = Params()
    return Model(P.harmonics, P.feet_convention, layout=LAYOUT.with_parameter(HARDENING),
                 leg_force=hardening_leg)


@pytest.fixture(scope="module")
def default_gait():
    return solve_gait(Params(), Design(0.25, 10.0))


def test_the_leg_knows_its_rates():
    """Leg.L_dot is dL/dt along the motion: central differences of L along (rdot, thetadot)."""
    P = Params()
    lengths = Model(P.harmonics, P.feet_convention, leg_force=lambda pv, leg: leg.L)
    rates = Model(P.harmonics, P.feet_convention, leg_force=lambda pv, leg: leg.L_dot)
    rest = Model(P.harmonics, P.feet_convention, leg_force=lambda pv, leg: leg.l_dot)
    assert not lengths.standard and model(P).standard
    p = LAYOUT.pack(P, Design(0.25, 10.0))
    s = np.array([0.001, 0.004, 0.05, -0.02, 0.27, 0.4])
    td, tau, h = np.array([0.0, 0.0, 0.01]), 0.013, 1e-6
    v = np.r_[s[3:], 0.0, 0.0, 0.0]
    for sigma in (1, -1):
        fd = (np.asarray(lengths.forces(s + h * v, tau + h, td, sigma, p))
              - np.asarray(lengths.forces(s - h * v, tau - h, td, sigma, p))) / (2 * h)
        np.testing.assert_allclose(np.asarray(rates.forces(s, tau, td, sigma, p)), fd,
                                   rtol=1e-7, atol=1e-10)
    dl = (np.asarray(model(P).design(tau + h, p)[7]) - np.asarray(model(P).design(tau - h, p)[7])) / (2 * h)
    np.testing.assert_allclose(np.asarray(rest.forces(s, tau, td, 1, p)), dl, rtol=1e-7, atol=1e-10)


def test_added_parameter_at_zero_is_the_default_gait(hard_model, default_gait):
    assert hard_model.layout.names[-1] == "k3_N_per_m3" and not hard_model.standard
    for params in (Params(), Params(values={"k3_N_per_m3": 0.0})):
        g = solve_gait(params, Design(0.25, 10.0), model=hard_model)
        assert g.success, g.message
        assert g.verification["passed"] and g.verification["method"] == "scipy"
        np.testing.assert_allclose(g.fixed_point, default_gait.fixed_point, rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.stance_durations, default_gait.stance_durations,
                                   rtol=0, atol=1e-12)


def test_added_parameter_changes_the_gait_and_is_verified(hard_model, default_gait):
    params, design = Params(values={"k3_N_per_m3": K3}), Design(0.25, 10.0)
    g = solve_gait(params, design, model=hard_model)
    assert g.success, g.message
    # the event-detecting simulation of the hardening model returns to the same fixed point
    ver = g.verification
    assert ver["passed"] and ver["method"] == "scipy" and ver["return_error"] < 1e-6
    shift = np.abs(g.fixed_point - default_gait.fixed_point)
    assert shift.max() > 1e-4       # the cubic term moves the gait
    # and the parameter is really in the physics: the paper's linear-spring model, simulated
    # from the new fixed point, does not come back; the hardening one does
    x = g.fixed_point
    linear = Simulator(Params(), design).run(section_to_state(x), strides=1)
    hard = Simulator(params, design, model=hard_model).run(section_to_state(x), strides=1)
    err = lambda stances: np.max(np.abs(state_to_section(stances[-1].s1) - x)[[0, 1, 3]])
    assert err(hard) < 1e-6 < 1e-4 < err(linear)
