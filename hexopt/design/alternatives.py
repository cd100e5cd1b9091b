"""The alternative input protocols at the end of Sect. 3.2: fixed hips with hip torques.

Instead of moving the hip along the body axis (d_i(t)), each leg keeps its hip fixed at
d_i e2 and gets a torque tau_i at the hip, besides its rest length l_i(t):

``torque``
    tau_i(t) is prescribed.
``torsion``
    a torsional hip spring, tau_i = -k_t psi_i, with psi_i the angle from a prescribed
    "zero-moment" direction u_i(t) (body frame) to the leg.

Mechanics of one massless leg (hip H = r + d_i e2, foot P fixed, q = H - P): the axial
spring carries F_a = k (l - |q|) along q/|q|; moment balance of the leg about the hip
makes the force on the body F = F_a q^ + (tau/|q|) q^perp (q^perp = q^ rotated by +90 deg,
so q x F = tau), and the body feels the reaction torque: I theta'' = sum (d_i e2 x F_i -
tau_i).  A stance ends at the first zero of an axial force F_a (the leg would extend past
its rest length).  With every hip at the COM (d_i = 0) the yaw equation is
I theta'' = -sum tau_i(t): it decouples, which the paper notes gives a double unit
eigenvalue.

Inputs follow from the same design path and foot forces as eqs. (9)-(11)
(:func:`hexopt.model.inputs.design_path`, :func:`~hexopt.model.inputs.design_forces`,
yaw neglected): F_a and tau are the axial component and the moment q x F of the design
force, l = |q| + F_a/k, and u_i is q^ turned by tau_i / k_t.  Right-tripod legs mirror the
left ones (feet, u_i; torques change sign).  The hips d_i are the ``d_shift`` entries of
the parameter vector (``Design.d_shift``), so the shooting code of
:mod:`hexopt.transcription` runs these models unchanged: they offer the same ``layout``,
``omega``, ``rhs`` and ``forces`` as :class:`hexopt.model.dynamics.Model`.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexopt.maps.poincare import full_stride_function, map_expressions
from hexopt.maps.stability import spectrum
from hexopt.sim.verify import verify_gait
from hexopt.model.inputs import design_forces, design_path, omega
from hexopt.params import LAYOUT, Design, Params, ParamView
from hexopt.sim.simulator import Simulator, design_touchdown_state, section_to_state, state_to_section
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.shooting import StanceGrid, propagate_function

KINDS = ("torque", "torsion")


def _design_leg_inputs(tau, pv: ParamView, harmonics, i):
    """Design-path q, |q|, axial force F_a, hip torque of leg i (left tripod, theta = 0)."""
    x, y, _, _ = design_path(tau, pv, harmonics)
    fx, fy = design_forces(tau, pv, harmonics)[i]
    (be1, be2), shift = pv.feet[i], pv.d_shift[i]
    qx, qy = x - be1, y + shift - be2
    L = ca.sqrt(qx ** 2 + qy ** 2)
    Fa = (fx * qx + fy * qy) / L
    torque = qx * fy - qy * fx
    return qx, qy, L, Fa, torque


class AltModel:
    """CasADi functions of a fixed-hip protocol, with the signatures of ``Model``.

    Attributes
    ----------
    layout : ParamLayout
        :data:`~hexopt.params.LAYOUT` (``p`` as for ``Model``).
    rhs : ``(s, tau, td, sigma, p) -> sdot``
    forces : ``(s, tau, td, sigma, p) -> F_a[3]``, axial forces [N] (the liftoff guard).
    outputs : ``(s, tau, td, sigma, p) -> (Fx[3], Fy[3], M_com[3], torque[3])`` foot forces
        [N] in the inertial frame, moments about the COM including the hip torque
        reactions [N m], and hip torques on the legs [N m].
    design : ``(tau, p) -> (Fx[3], Fy[3], l[3], torque[3])`` design forces and inputs.
    """

    def __init__(self, harmonics, convention, kind, k_t):
        if kind not in KINDS:
            raise ValueError(f"kind = {kind!r}: one of {KINDS}")
        self.harmonics, self.convention, self.kind, self.k_t = harmonics, convention, kind, k_t
        self.layout = LAYOUT
        s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), LAYOUT.sym("p")
        tau, sigma = ca.SX.sym("tau"), ca.SX.sym("sigma")
        pv = LAYOUT.view(p)
        tri = pv.tripod(sigma)
        k_leg = pv.k_N_per_m
        x, y, th = s[0], s[1], s[2]
        e2 = (-ca.sin(th), ca.cos(th))
        th_f = td[2] if convention == "physical" else th
        c, sn = ca.cos(th_f), ca.sin(th_f)
        Fa_l, Fx_l, Fy_l, M_l, T_l, dFx, dFy, l_l, tq_l = ([] for _ in range(9))
        for i in range(3):
            qx0, qy0, L0, Fa0, torque0 = _design_leg_inputs(tau, pv, harmonics, i)
            l = L0 + Fa0 / k_leg
            be1, be2 = tri.feet[i]
            px, py = td[0] + be1 * c - be2 * sn, td[1] + be1 * sn + be2 * c
            d = pv.d_shift[i]
            qx, qy = x + d * e2[0] - px, y + d * e2[1] - py
            L = ca.sqrt(qx ** 2 + qy ** 2)
            ux, uy = qx / L, qy / L
            Fa = k_leg * (l - L)
            if kind == "torque":
                tq = sigma * torque0
            else:
                # zero-moment direction in the body frame (mirrored for the right tripod)
                psi0 = torque0 / k_t
                zx = ca.cos(psi0) * qx0 / L0 - ca.sin(psi0) * qy0 / L0
                zy = ca.sin(psi0) * qx0 / L0 + ca.cos(psi0) * qy0 / L0
                zx = sigma * zx
                qbx = ca.cos(th) * ux + ca.sin(th) * uy      # leg direction, body frame
                qby = -ca.sin(th) * ux + ca.cos(th) * uy
                psi = ca.atan2(zx * qby - zy * qbx, zx * qbx + zy * qby)
                tq = -k_t * psi
            Ft = tq / L
            Fx, Fy = Fa * ux - Ft * uy, Fa * uy + Ft * ux
            M = d * (e2[0] * Fy - e2[1] * Fx) - tq
            for lst, v in zip((Fa_l, Fx_l, Fy_l, M_l, T_l), (Fa, Fx, Fy, M, tq)):
                lst.append(v)
            fd = design_forces(tau, pv, harmonics)[i]
            dFx.append(fd[0])
            dFy.append(fd[1])
            l_l.append(l)
            tq_l.append(torque0)
        sdot = ca.vertcat(s[3], s[4], s[5], sum(Fx_l) / pv.m_kg, sum(Fy_l) / pv.m_kg,
                          sum(M_l) / pv.I_kg_m2)
        args, names = [s, tau, td, sigma, p], ["s", "tau", "td", "sigma", "p"]
        self.rhs = ca.Function("alt_rhs", args, [sdot], names, ["sdot"])
        self.forces = ca.Function("alt_forces", args, [ca.vertcat(*Fa_l)], names, ["F"])
        self.outputs = ca.Function("alt_outputs", args,
                                   [ca.vertcat(*v) for v in (Fx_l, Fy_l, M_l, T_l)],
                                   names, ["Fx", "Fy", "M_com", "torque"])
        self.design = ca.Function("alt_design", [tau, p],
                                  [ca.vertcat(*v) for v in (dFx, dFy, l_l, tq_l)],
                                  ["tau", "p"], ["Fx", "Fy", "l", "torque"])

    def omega(self, p):
        """Stride angular frequency Omega = 2 pi f [rad/s] of ``p``."""
        return omega(self.layout.view(p))


@functools.lru_cache(maxsize=None)
def alt_model(harmonics, convention, kind, k_t=None) -> AltModel:
    """The (cached) fixed-hip model; ``k_t`` [N m/rad] only for ``kind="torsion"``."""
    return AltModel(harmonics, convention, kind, None if kind == "torque" else float(k_t))


def hip_positions(params: Params, where: str, V_des=0.25, f_hz=10.0):
    """Fixed hip positions d_1..d_3 along e2 [m].

    ``"com"``: all at the COM; ``"joints"``: at the e2 coordinate of the coxa-femur
    joints (``Params.joints``); ``"mean"``: the stance mean of the moving-hip protocol's
    d_i(t) (eq. 10) at (V_des, f_hz).
    """
    if where == "com":
        return (0.0, 0.0, 0.0)
    if where == "joints":
        return tuple(float(j[1]) for j in params.joints)
    if where == "mean":
        from hexopt.model.dynamics import model
        d = Design(V_des, f_hz)
        tau = np.linspace(0.0, math.pi / d.omega, 401)
        out = np.asarray(model(params).design.map(tau.size)(tau[None, :], LAYOUT.pack(params, d))[6])
        return tuple(float(v) for v in out.mean(axis=1))
    raise ValueError(f"hips = {where!r}: 'com', 'joints' or 'mean'")


@dataclass
class AltGait:
    """A periodic gait of a fixed-hip protocol (see :func:`solve_alternative`)."""

    kind: str
    hips_m: tuple
    k_t: float | None
    V_des: float
    f_hz: float
    success: bool
    message: str
    fixed_point: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    stance_duration: float = float("nan")
    liftoff_legs: list = field(default_factory=list)
    mean_speed: float = float("nan")
    eigenvalues: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    spectral_radius: float = float("nan")
    verification: dict | None = None
    force_mismatch: float = float("nan")
    time_s: float = 0.0
    grid: StanceGrid | None = None

    @property
    def stable(self):
        return bool(self.success and self.spectral_radius < 1.0)

    def to_dict(self):
        return {"kind": self.kind, "hips_m": list(self.hips_m), "k_t_N_m_per_rad": self.k_t,
                "V_des": self.V_des, "f_hz": self.f_hz, "success": self.success,
                "message": self.message, "fixed_point": [float(v) for v in self.fixed_point],
                "stance_duration_s": self.stance_duration, "liftoff_legs": self.liftoff_legs,
                "mean_speed": self.mean_speed,
                "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
                "eigenvalue_moduli": [float(abs(z)) for z in self.eigenvalues],
                "spectral_radius": self.spectral_radius, "stable": self.stable,
                "verification": self.verification,
                "foot_force_mismatch_rel": self.force_mismatch, "time_s": self.time_s}


class _AltSimulator(Simulator):
    """The event-detecting simulator running a fixed-hip model."""

    def __init__(self, params, design, mdl):
        super().__init__(params, design, model=mdl)


def solve_alternative(params: Params, V_des=0.25, f_hz=10.0, kind="torque", hips="com",
                      k_t=None, intervals=40, substeps=1) -> AltGait:
    """Find, analyse and verify the straight periodic gait of a fixed-hip protocol.

    Multiple shooting as for the moving-hip model (the symmetric formulation of
    :class:`~hexopt.transcription.periodic.GaitNLP`), started from the design touchdown
    state; every lifting leg and both grids (stance ending before / after pi/Omega) are
    tried until the event-detecting simulation confirms the gait.

    Parameters
    ----------
    kind : {"torque", "torsion"}
    hips : {"com", "joints", "mean"} or 3 floats
        Fixed hip positions along e2 [m] (see :func:`hip_positions`).
    k_t : float
        Torsional hip stiffness [N m/rad] (``kind="torsion"``).
    intervals, substeps : int
        Shooting grid (a stiff torsional spring needs more steps).
    """
    t0 = time.perf_counter()
    d_hips = hip_positions(params, hips, V_des, f_hz) if isinstance(hips, str) else tuple(hips)
    if kind == "torsion" and not (k_t and k_t > 0):
        raise ValueError(f"k_t = {k_t!r}: a torsional stiffness > 0 N m/rad is needed")
    mdl = alt_model(params.harmonics, params.feet_convention, kind, k_t)
    design = Design(V_des, f_hz, d_shift=d_hips, l_follows_shift=True)
    p = LAYOUT.pack(params, design)
    half = math.pi / design.omega
    s0 = design_touchdown_state(params, Design(V_des, f_hz))
    out = AltGait(kind, d_hips, k_t, V_des, f_hz, False, "no gait found")
    sim = _AltSimulator(params, design, mdl)
    e = np.eye(3)
    for kink in (False, True):
        grid = StanceGrid(intervals, kink, substeps)
        nlp = _alt_nlp(mdl, grid)
        T0 = 0.95 * half if not kink else 1.05 * half
        nodes = np.asarray(propagate_function(mdl, grid)(s0, T0, 1.0, p))
        w0 = nlp.pack(s0, [(nodes, T0)])
        for lift in (2, 0, 1):
            res = nlp.solve(p, [lift], w0)
            if not res.success:
                continue
            s_fp, stances, _ = nlp.unpack(res.w)
            T = stances[0][1]
            x = state_to_section(s_fp)
            legs = [lift + 1, lift + 4]
            fn = full_stride_function(mdl, grid, grid)
            x1, DP, *_rest = fn(x, T, T, p, e[lift], e[lift])
            ver = verify_gait(sim, x, [T, T], legs, np.asarray(DP))
            if not ver["passed"]:
                out.message = f"simulation disagrees: {ver['message']}"
                continue
            spec = spectrum(np.asarray(DP))
            s_end = np.asarray(_rest[-1]).ravel()
            out.success, out.message = True, "gait found and verified"
            out.fixed_point, out.stance_duration, out.liftoff_legs = x, float(T), legs
            out.mean_speed = float(math.hypot(s_end[0], s_end[1]) / (2 * T))
            out.eigenvalues, out.spectral_radius = spec.eigenvalues, spec.spectral_radius
            out.verification = ver
            out.force_mismatch = _force_mismatch(mdl, sim, x, p)
            out.grid = grid
            out.time_s = time.perf_counter() - t0
            return out
    out.time_s = time.perf_counter() - t0
    return out


@functools.lru_cache(maxsize=16)
def _alt_nlp(mdl, grid):
    return GaitNLP(mdl, "symmetric", (grid,))


def _force_mismatch(mdl, sim, x, p, samples=101):
    """max |F - F_design| / max |F_design| over the left stance of the gait (foot forces)."""
    st = sim.stance(section_to_state(x), 1, samples=samples)
    tau = st.t - st.t0
    o = mdl.outputs.map(tau.size)(st.s.T, tau[None, :], st.s0[:3], 1.0, p)
    dsg = mdl.design.map(tau.size)(tau[None, :], p)
    F = np.vstack([np.asarray(o[0]), np.asarray(o[1])])
    Fd = np.vstack([np.asarray(dsg[0]), np.asarray(dsg[1])])
    return float(np.abs(F - Fd).max() / np.abs(Fd).max())


def fixed_duration_jacobian(params: Params, gait: AltGait) -> np.ndarray:
    """Jacobian (4x4, section coordinates) of the stride map with the stance durations held
    at the gait's (clock-driven switching instead of liftoff at F_a = 0)."""
    mdl = alt_model(params.harmonics, params.feet_convention, gait.kind, gait.k_t)
    grid = gait.grid
    p = LAYOUT.pack(params, Design(gait.V_des, gait.f_hz, d_shift=gait.hips_m))
    x, T = ca.MX.sym("x", 4), ca.MX.sym("T")
    m = map_expressions(mdl, (grid, grid), x, [T, T], p, [ca.DM.zeros(3)] * 2, event_times=False)
    f = ca.Function("fixed_T", [x, T], [m.DP])
    return np.asarray(f(gait.fixed_point, gait.stance_duration))
