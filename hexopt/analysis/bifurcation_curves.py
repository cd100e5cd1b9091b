"""Bifurcation curves of straight gaits in the (V_des, f) plane by two-parameter continuation.

A straight gait is a root of the symmetric gait equations r(z, p) = 0 (5 equations in
z = [theta0, xdot0, ydot0, thetadot0, T]: touchdown state of the left stance and its
duration [s]; :func:`~hexopt.transcription.periodic.condensed_function`).  Its stability
is that of the reflected half-stride map R = S o H: the full-stride multipliers are
lambda = mu^2, mu the eigenvalues of the 3x3 block B of DR on (v, delta, omega) (rows and
columns 0, 1, 3; the heading column only adds the trivial mu = -1).  A bifurcation is a
zero of a smooth *test function* of B (with char. polynomial
mu^3 + a2 mu^2 + a1 mu + a0 = det(mu I - B)):

================  =========================  ==============================================
kind              tau                        vanishes when
================  =========================  ==============================================
pitchfork         det(B + I)                 mu = -1 (lambda = +1, antisymmetric: Fig. 12)
fold              det(B - I)                 mu = +1 (lambda = +1, fold of straight gaits)
neimark-sacker    1 - a0^2 + a0 a2 - a1      mu1 mu2 = 1: a complex pair on the unit circle
                                             (lambda = -1, a flip, when mu = +-i); also a
                                             real pair with product 1 (a neutral saddle,
                                             flagged: not a bifurcation)
================  =========================  ==============================================

In the multipliers the three are prod (1 + mu_i), prod (mu_i - 1) and
prod_{i<j} (1 - mu_i mu_j) (expand the last with a2 = -sum mu_i, a1 = sum mu_i mu_j,
a0 = -mu1 mu2 mu3).
Appending tau(z, p(V, f)) = 0 to the gait equations gives 6 equations in the 7 unknowns
y = (z, V_des, f): a curve, followed by pseudo-arclength continuation
(:func:`hexopt.analysis.arclength.trace`) with exact derivatives (CasADi AD of the exact
DR, itself the implicit-function-theorem Jacobian of the discrete RK4 scheme), the
parameter dependence p(V, f) of the design law by central differences (the touchdown laws
are affine in V_des and f enters only Omega = 2 pi f, so this is exact to rounding).

A point of a bifurcation curve is on the *stability boundary* (rho = 1) only where the
crossing multipliers are the dominant ones; elsewhere the curve runs inside the unstable
region.  Each point records which (``on_boundary``).

>>> curve = trace_curve(seed_gait, design_at, box=((0.1, 0.6), (5.0, 20.0)))  # doctest: +SKIP
>>> curve.stop_reasons                                                      # doctest: +SKIP
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import casadi as ca
import numpy as np

from hexopt.analysis.arclength import gait_equations, tangent, trace
from hexopt.analysis.bifurcation import half_multipliers
from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.maps.poincare import half_stride_jacobian, state_to_section_sym
from hexopt.compiled import LazyFunction, lazy_function
from hexopt.errors import ParameterError
from hexopt.model.dynamics import Model, model, recipe_of
from hexopt.numerics.newton import augmented, newton
from hexopt.results.records import CurveEnd, GaitStatus, Stop, stop_end
from hexopt.transcription.shooting import StanceGrid

#: gcc flags of the test functions: -O1 compiles them in ~1 min (-O2: ~4 min) and runs at
#: ~6 ms per call (-O2: ~4 ms, uncompiled: ~25 ms).
FLAGS = ("-O1",)

#: Test-function kinds, in the order of the outputs of :func:`tau_function`.
KINDS = ("pitchfork", "fold", "neimark-sacker")
#: Section coordinates (v, delta, omega) of the nontrivial block B of DR.
BLOCK = [0, 1, 3]
#: Scale of y = (theta0 [rad], xdot0, ydot0 [m/s], thetadot0 [rad/s], T [s], V_des [m/s],
#: f [Hz]) for the arclength: one unit is a typical change along a curve.
SCALE = np.array([0.1, 0.1, 0.1, 1.0, 0.01, 0.05, 1.0])
#: Imaginary part [-] above which the critical pair of a Neimark-Sacker point is complex.
COMPLEX_TOL = 1e-7
#: rho - 1 below which a curve point counts as on the stability boundary.
BOUNDARY_TOL = 1e-6


def char_coefficients(B):
    """(a2, a1, a0) of det(mu I - B) = mu^3 + a2 mu^2 + a1 mu + a0 for a 3x3 ``B``.

    Works on numpy arrays and CasADi expressions alike.
    """
    a2 = -(B[0, 0] + B[1, 1] + B[2, 2])
    a1 = (B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0] + B[0, 0] * B[2, 2] - B[0, 2] * B[2, 0]
          + B[1, 1] * B[2, 2] - B[1, 2] * B[2, 1])
    det = (B[0, 0] * (B[1, 1] * B[2, 2] - B[1, 2] * B[2, 1])
           - B[0, 1] * (B[1, 0] * B[2, 2] - B[1, 2] * B[2, 0])
           + B[0, 2] * (B[1, 0] * B[2, 1] - B[1, 1] * B[2, 0]))
    return a2, a1, -det


def tau_values(B):
    """The test functions (pitchfork, fold, neimark-sacker) of a 3x3 block ``B``.

    det(B + I) = -p(-1) and det(B - I) = -p(1) from the characteristic polynomial p; the
    third is 1 - a0^2 + a0 a2 - a1.  Works on numpy arrays and CasADi expressions.
    """
    a2, a1, a0 = char_coefficients(B)
    return (1 - a2 + a1 - a0, -(1 + a2 + a1 + a0), 1 - a0 * a0 + a0 * a2 - a1)


@functools.lru_cache(maxsize=None)
def tau_function(mdl: Model, grid: StanceGrid) -> LazyFunction:
    """``(z[5], p, e[3]) -> (tau[3], tau_z[3,5], tau_p[3,mdl.layout.size], DR[4,4])``.

    ``tau`` are the test functions in the order of :data:`KINDS`, evaluated on DR at the
    symmetric touchdown state s0 = (0, 0, theta0, xdot0, ydot0, thetadot0) with stance
    duration T = z[4] and lifting leg selector ``e``; ``tau_z``, ``tau_p`` their exact
    gradients.
    """
    def build():
        z, p, e = ca.MX.sym("z", 5), mdl.layout.sym("p", "MX"), ca.MX.sym("e", 3)
        x = state_to_section_sym(ca.vertcat(0, 0, z[:4]))
        DR = half_stride_jacobian(mdl, grid)(x, z[4], p, e)
        tau = ca.vertcat(*tau_values(DR[BLOCK, BLOCK]))
        return ca.Function("bifurcation_tests", [z, p, e],
                           [tau, ca.jacobian(tau, z), ca.jacobian(tau, p), DR],
                           ["z", "p", "e"], ["tau", "tau_z", "tau_p", "DR"])

    return lazy_function(build, "bifurcation_tests", recipe_of(mdl, repr(grid)), FLAGS)


def seed_kind(multipliers) -> str:
    """Test-function kind of the multiplier nearest the unit circle (3 nontrivial mu)."""
    mu = np.asarray(multipliers, complex)
    crit = mu[np.argmin(np.abs(np.abs(mu) - 1.0))]
    if abs(crit.imag) > COMPLEX_TOL:
        return "neimark-sacker"
    return "pitchfork" if crit.real < 0 else "fold"


@dataclass
class CurveSystem:
    """The augmented system F(y) = [r(z, p); tau_kind(z, p)] = 0 in y = (z, V_des, f).

    Attributes
    ----------
    mdl : Model
    grid : StanceGrid
        Shooting grid of the stance (fixed along the curve).
    lift : int
        Index 0-2 of the lifting leg within the tripod.
    kind : str
        One of :data:`KINDS`.
    design_at : callable
        ``(V_des [m/s], f [Hz]) -> Design``: the design law of the plane.
    params : Params
    """

    mdl: Model
    grid: StanceGrid
    lift: int
    kind: str
    design_at: Callable
    params: object
    _memo: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ParameterError("kind", self.kind, f"one of {KINDS}")
        self.e = np.eye(3)[self.lift]
        self.equations = gait_equations(self.mdl, "symmetric", (self.grid,))
        self.tests = tau_function(self.mdl, self.grid)

    def p(self, V, f) -> np.ndarray:
        """Parameter vector (mdl.layout.size,) at (V_des [m/s], f [Hz])."""
        return self.mdl.layout.pack(self.params, self.design_at(V, f))

    def dp(self, V, f) -> np.ndarray:
        """dp/d(V_des, f), shape (mdl.layout.size, 2), by central differences (exact for affine laws)."""
        hV, hf = 1e-6, 1e-6 * max(abs(f), 1.0)
        return np.column_stack([(self.p(V + hV, f) - self.p(V - hV, f)) / (2 * hV),
                                (self.p(V, f + hf) - self.p(V, f - hf)) / (2 * hf)])

    def evaluate(self, y) -> dict:
        """Everything at ``y`` (7,): residuals, Jacobian, forces, test values, DR (memoised)."""
        y = np.asarray(y, float)
        key = y.tobytes()
        if key not in self._memo:
            z, V, f = y[:5], y[5], y[6]
            if not (V > 0 and f > 0 and z[4] > 0):
                raise ValueError(f"outside the domain: V_des = {V}, f = {f}, T = {z[4]}")
            p, dp = self.p(V, f), self.dp(V, f)
            r, r_z, r_p, F = (np.asarray(a) for a in self.equations(z, p, self.e))
            tau, tau_z, tau_p, DR = (np.asarray(a) for a in self.tests(z, p, self.e))
            i = KINDS.index(self.kind)
            J = np.vstack([np.hstack([r_z, r_p @ dp]), np.r_[tau_z[i], tau_p[i] @ dp][None, :]])
            self._memo.clear()  # the last point only: the corrector asks for it twice
            self._memo[key] = dict(F=np.r_[r.ravel(), tau[i, 0]], J=J, forces=F, tau=tau.ravel(),
                                   DR=DR, omega=float(self.mdl.omega(p)))
        return self._memo[key]

    def __call__(self, y):
        out = self.evaluate(y)
        return out["F"], out["J"]


def _multipliers(DR) -> np.ndarray:
    """The 3 nontrivial multipliers mu of DR (eigenvalues of B), by decreasing modulus."""
    mu = np.linalg.eigvals(np.asarray(DR)[np.ix_(BLOCK, BLOCK)])
    return mu[np.argsort(-np.abs(mu))]


def _pair_complex(mu) -> bool:
    """Whether the pair of multipliers with product nearest 1 is complex."""
    pairs = [(0, 1), (0, 2), (1, 2)]
    i, j = min(pairs, key=lambda ij: abs(mu[ij[0]] * mu[ij[1]] - 1.0))
    return bool(abs(mu[i].imag) > COMPLEX_TOL and abs(mu[j].imag) > COMPLEX_TOL)


def point_record(system: CurveSystem, y) -> dict:
    """JSON-able record of a curve point ``y``."""
    ev = system.evaluate(y)
    mu = _multipliers(ev["DR"])
    rho = float(np.max(np.abs(mu)) ** 2)
    rec = {"V_des": float(y[5]), "f_hz": float(y[6]), "z": [float(v) for v in y[:5]],
           "stance_duration": float(y[4]), "half_period": math.pi / ev["omega"],
           "multipliers": [[float(m.real), float(m.imag)] for m in mu],
           "eigenvalues": [[float((m * m).real), float((m * m).imag)] for m in mu],
           "spectral_radius": rho, "on_boundary": bool(rho < 1.0 + BOUNDARY_TOL),
           "tau_values": dict(zip(KINDS, map(float, ev["tau"]))),
           "residual": float(np.max(np.abs(ev["F"])))}
    if system.kind == "neimark-sacker":
        rec["pair_complex"] = _pair_complex(mu)
    return rec


def _force_violation(forces, lift) -> str:
    """Why the stance is inconsistent (a force <= 0 before liftoff), or ''."""
    F = np.asarray(forces)
    before = F[:, :-1]
    if before.size and before.min() <= 0:
        step, = np.unravel_index(np.argmin(before.min(axis=0)), before.shape[1:])
        leg = int(np.argmin(before[:, step])) + 1
        return f"the force of leg {leg} reaches zero before liftoff (RK4 step {step + 1})"
    others = [j for j in range(3) if j != lift]
    if F[others, -1].min() <= 0:
        return f"another leg's force is <= 0 at liftoff: {F[:, -1].tolist()}"
    return ""


#: Prefix of the messages of stop reasons whose last point is not a valid gait (it is
#: dropped; code reads ``Stop.end.invalid``).
INVALID = "invalid point: "


def _stop(system: CurveSystem, box, start, closure):
    """``stop(y, t, k)`` for :func:`trace`: box, kink, forces, closure of the curve.

    Returns a :class:`~hexopt.results.records.Stop` (or ""); ends with
    ``CurveEnd.invalid`` (kink, force sign) mean the point found is not a consistent gait
    of this grid and lifting leg.
    """
    (v_lo, v_hi), (f_lo, f_hi) = box

    def stop(y, t, k):
        V, f, T = y[5], y[6], y[4]
        at = f"at V_des = {V:.6g} m/s, f = {f:.6g} Hz"
        ev = system.evaluate(y)
        half = math.pi / ev["omega"]
        if not system.grid.kink and T >= half:
            return Stop(CurveEnd.KINK, f"{INVALID}stance duration reached pi/Omega {at} "
                                       "(the grid has no kink node)")
        if system.grid.kink and T <= half:
            return Stop(CurveEnd.KINK, f"{INVALID}stance duration fell below pi/Omega {at}")
        why = _force_violation(ev["forces"], system.lift)
        if why:
            return Stop(CurveEnd.FORCE_SIGN, f"{INVALID}{why} {at}")
        if not (v_lo <= V <= v_hi and f_lo <= f <= f_hi):
            return Stop(CurveEnd.LEFT_BOX, f"left the box {at}")
        if k > 3 and np.linalg.norm((y[5:] - start[5:]) / SCALE[5:]) < closure:
            return Stop(CurveEnd.CLOSED, "closed: back at the seed")
        return ""
    return stop


@dataclass
class BifurcationCurve:
    """A traced bifurcation curve.

    Attributes
    ----------
    kind : str
        Test function followed (:data:`KINDS`).
    seed : dict
        ``V_des`` [m/s], ``f_hz`` [Hz] of the seed gait.
    points : list of dict
        :func:`point_record` per point, ordered along the curve (the seed inside).
    stop_reasons : list of 2 Stop
        Why each direction ended (backward, forward): messages, each with its
        :class:`~hexopt.results.records.CurveEnd` as ``.end`` (:attr:`ends`).
    lift, grid : int, StanceGrid
        Lifting leg (0-2 in the tripod) and shooting grid along the curve.
    time_s : float
        Wall time of the trace [s] (verification excluded).
    """

    kind: str
    seed: dict
    points: list
    stop_reasons: list
    lift: int
    grid: StanceGrid
    system: CurveSystem = field(repr=False, default=None)
    time_s: float = float("nan")

    @property
    def ends(self) -> list:
        """The :class:`~hexopt.results.records.CurveEnd` of each direction."""
        return [r.end for r in self.stop_reasons]

    @property
    def V(self) -> np.ndarray:
        return np.array([p["V_des"] for p in self.points])

    @property
    def f(self) -> np.ndarray:
        return np.array([p["f_hz"] for p in self.points])

    def y(self, i) -> np.ndarray:
        p = self.points[i]
        return np.r_[p["z"], p["V_des"], p["f_hz"]]

    def at_speed(self, V_des: float, tol: float = 1e-12) -> list[dict]:
        """Curve points at exactly ``V_des`` [m/s]: one per crossing of the polyline.

        Each is Newton-corrected on F(y) = 0, y_V = V_des from the linear interpolation
        between the two points around it; crossings that do not converge are left out.
        """
        out = []
        V = self.V
        for i in range(len(V) - 1):
            if (V[i] - V_des) * (V[i + 1] - V_des) > 0 or V[i] == V[i + 1]:
                continue
            if V[i + 1] == V_des and i + 2 < len(V):
                continue  # counted in the next segment
            w = (V_des - V[i]) / (V[i + 1] - V[i])
            y = _fix_speed(self.system, (1 - w) * self.y(i) + w * self.y(i + 1), V_des, tol)
            if y is not None:
                out.append(point_record(self.system, y))
        return out

    def interpolate_f(self, V_des: float) -> list[float]:
        """f [Hz] of the polyline (linear between points) at each crossing of ``V_des``."""
        V, f, out = self.V, self.f, []
        for i in range(len(V) - 1):
            if (V[i] - V_des) * (V[i + 1] - V_des) <= 0 and V[i] != V[i + 1]:
                w = (V_des - V[i]) / (V[i + 1] - V[i])
                out.append(float((1 - w) * f[i] + w * f[i + 1]))
        return out

    def to_dict(self) -> dict:
        return {"kind": self.kind, "seed": self.seed, "lift_leg": self.lift + 1,
                "intervals": self.grid.n, "kink": self.grid.kink, "substeps": self.grid.substeps,
                "stop_reasons": self.stop_reasons, "n_points": len(self.points),
                "V_des": self.V.tolist(), "f_hz": self.f.tolist(),
                "on_boundary": [p["on_boundary"] for p in self.points],
                "points": self.points, "time_s": self.time_s,
                "units": {"V_des": "m/s", "f_hz": "Hz", "z": "[rad, m/s, m/s, rad/s, s]",
                          "stance_duration": "s", "half_period": "s"}}


def _fix_speed(system, y, V_des, tol=1e-12, max_iter=12):
    """Newton on [F(y); y_V - V_des] = 0 (square) from ``y`` with y_V = V_des; None if it
    fails.  Full steps, converged when max |dy / SCALE| <= ``tol`` (the step applied)."""
    y = np.array(y, float)
    y[5] = V_des
    row = np.zeros(7)
    row[5] = 1.0
    # y_V stays at V_des: the added row moves only the other unknowns (its residual is 0)
    sol = newton(augmented(system, row, lambda _: 0.0), y, tol=tol, max_iter=max_iter,
                 step_weights=SCALE, take_last_step=True, catch=(ArithmeticError, ValueError))
    return sol.z if sol.converged else None


def seed_vector(gait: Gait) -> np.ndarray:
    """y = (theta0, xdot0, ydot0, thetadot0, T, V_des, f) of a symmetric gait."""
    if not gait.success or not gait.symmetric:
        raise ParameterError("seed", gait.message, "a successful symmetric (straight) gait")
    return np.r_[gait.touchdown_state()[2:], gait.stance_durations[0], gait.design.V_des,
                 gait.design.f_hz]


def trace_curve(seed: Gait, design_at: Callable, box, kind: str | None = None, *,
                ds: float = 0.2, max_points: int = 150) -> BifurcationCurve:
    """Follow the bifurcation curve through ``seed`` in both directions.

    Parameters
    ----------
    seed : Gait
        A symmetric gait on (or next to) the bifurcation, e.g. a located boundary point.
    design_at : callable
        ``(V_des [m/s], f [Hz]) -> Design``, the design law of the plane.
    box : ((V_lo, V_hi), (f_lo, f_hi))
        Region [m/s], [Hz] to stay in.
    kind : str, optional
        Test function (:data:`KINDS`); default from the seed's multiplier nearest the
        unit circle.
    ds : float
        Initial step in scaled arclength (:data:`SCALE`: 0.2 is ~0.2 Hz or ~0.01 m/s).
    max_points : int
        Points per direction at most.

    Returns
    -------
    BifurcationCurve
        Each direction ends (``stop_reasons``) when the curve leaves the box, the stance
        duration reaches pi/Omega (the grid's kink node would be needed), a force of the
        tripod reaches zero before liftoff (the lifting leg would change), the curve
        closes, or the corrector fails.
    """
    t0 = time.perf_counter()
    mdl = model(seed.params)
    y0 = seed_vector(seed)
    lift = seed.liftoff_legs[0] - 1
    grid = seed.grids[0]
    if kind is None:
        kind = seed_kind(half_multipliers(seed))
    system = CurveSystem(mdl, grid, lift, kind, design_at, seed.params)
    _, J = system(y0)
    t_start = tangent(J, SCALE) * SCALE
    halves, reasons = [], []
    for sign in (-1.0, 1.0):
        pts, why = trace(system, y0, sign * t_start, ds, scale=SCALE, max_points=max_points,
                         ds_max=4 * ds, stop=_stop(system, box, y0, 0.75 * ds))
        why = Stop(stop_end(why, len(pts), max_points), why)
        ys = [p.y for p in pts]
        halves.append(ys[:-1] if why.end.invalid and len(ys) > 1 else ys)
        reasons.append(why)
        if why.end is CurveEnd.CLOSED:
            reasons.append(Stop(CurveEnd.NOT_TRACED, "not traced: the curve closed"))
            break
    ys = halves[0][::-1] + (halves[1][1:] if len(halves) > 1 else [])
    points = [point_record(system, y) for y in ys]
    seed_rec = {"V_des": float(y0[5]), "f_hz": float(y0[6])}
    return BifurcationCurve(kind, seed_rec, points, reasons, lift, grid, system,
                            time.perf_counter() - t0)


def verify_point(curve: BifurcationCurve, point: dict, options: SolverOptions | None = None) -> dict:
    """Re-solve the gait at a curve point's (V_des, f) with the full verification.

    The solve starts from the traced state on the curve's grid.  Where the simulation
    check fails (long stances: the RK4 error exceeds the return tolerance) it is repeated
    on grids twice and four times as fine, as the region columns do.

    Returns
    -------
    dict
        ``V_des`` [m/s], ``f_hz`` [Hz], ``verified`` (the simulation check passed),
        ``intervals`` (of the solve reported), ``spectral_radius``, ``rho_error`` =
        |rho - 1| (only for points on the stability boundary; on a finer grid it includes
        the change of discretisation), ``rho_curve_error`` = |rho - rho_curve|,
        ``state_error`` = max |z_solve - z_curve| (curve grid only), ``same_lift``,
        ``message``.
    """
    system = curve.system
    base = options or SolverOptions(intervals=curve.grid.n, substeps=curve.grid.substeps)
    V, f = point["V_des"], point["f_hz"]
    z = np.asarray(point["z"])
    for refine in (1, 2, 4):
        opts = replace(base, intervals=refine * base.intervals)
        g = solve_gait(system.params, system.design_at(V, f), opts,
                       initial_state=np.r_[0.0, 0.0, z[:4]], initial_durations=[z[4]])
        if g.success or g.status is not GaitStatus.VERIFICATION_FAILED:
            break
    out = {"V_des": V, "f_hz": f, "verified": bool(g.success), "intervals": opts.intervals,
           "message": g.message}
    if g.spectrum is not None:
        zs = np.r_[g.touchdown_state()[2:], g.stance_durations[0]]
        out.update(rho_error=abs(g.spectral_radius - 1.0) if point["on_boundary"] else None,
                   spectral_radius=g.spectral_radius,
                   rho_curve_error=abs(g.spectral_radius - point["spectral_radius"]),
                   state_error=float(np.max(np.abs(zs - z))) if refine == 1 else None,
                   same_lift=bool(g.liftoff_legs and g.liftoff_legs[0] - 1 == curve.lift))
    return out


def verify_curve(curve: BifurcationCurve, every: int = 5, options: SolverOptions | None = None) -> list:
    """:func:`verify_point` at both ends and every ``every``-th point of ``curve``."""
    n = len(curve.points)
    idx = sorted(set(range(0, n, every)) | {n - 1}) if n else []
    return [dict(index=i, **verify_point(curve, curve.points[i], options)) for i in idx]
