"""Exact parameter sensitivities of a periodic gait and of its stability.

For a solved gait, the derivatives with respect to every entry of the parameter vector p
(:data:`hexopt.params.LAYOUT`: ``V_des``, ``f_hz``, ``m_kg``, ``I_kg_m2``, ``k_N_per_m``,
the feet ``b1_e1`` ... ``b3_e2``, the amplitudes ``A1_x`` ... ``A3_y``, the hip shifts and
the joints) of

- the fixed point x* = (v, delta, theta, omega) [m/s, rad, rad, rad/s];
- the mean speed <v> [m/s] and the stride period [s];
- the modulus of each nontrivial eigenvalue of the stride map (the modulus of a complex
  pair, which both members share), the spectral radius and the margin 1 - rho;
- the moment cost of a stride [N^2 m^2 s] (Sect. 4.3: the integral of the summed squared
  coxa-femur moments, on the shooting nodes), the one result the joints ``c*`` enter.

Method (docs/design.md, "Sensitivities"):

1. **Implicit function theorem on the shooting equations.**  The gait solves the square
   condensed system r(z, p) = 0 of :func:`~hexopt.transcription.periodic.
   condensed_function` (periodicity and the liftoff guards; z = touchdown unknowns and the
   stance durations, so the event times are unknowns of the system).  Hence
   dz/dp = -r_z^-1 r_p, with both Jacobians exact (CasADi).
2. **Outputs** y(z, p) (fixed point, <v>, period and the 3x3 block B of the event-corrected
   full-stride Jacobian DP of :func:`~hexopt.maps.poincare.map_expressions`) are
   differentiated totally: dy/dp = y_z dz/dp + y_p.  For B this is an exact second
   derivative of the discrete map (CasADi differentiates the event-corrected Jacobian
   expression once more, saltation terms included).
3. **Eigenvalue perturbation.**  For a simple eigenvalue lambda of B with right and left
   eigenvectors v, u: d lambda = u^H dB v / (u^H v); for the modulus
   d|lambda| = Re(conj(lambda) d lambda) / |lambda|.

Repeated eigenvalues: an eigenvalue that is not simple (semisimple or defective) has no
derivative (it splits, for a defective one like a square root).  Such an eigenvalue gets
:attr:`~hexopt.results.records.DerivativeStatus.REPEATED` and NaN derivatives.  The
spectral radius is a maximum: where two eigenvalues that are not one complex-conjugate
pair share the largest modulus it is not differentiable; it then gets ``TIED``, NaN
derivatives, and the one-sided derivatives d rho/dp at p+ (the largest of the tied
derivatives) and at p- (the smallest) in :attr:`Sensitivity.one_sided`.

Elasticities d ln y / d ln p = (p / y) dy/dp are NaN where p = 0 (e.g. the hip shifts at
their default 0) or y = 0 (e.g. delta, theta, omega of a straight gait).

>>> gait = solve_gait(Params(), Design(0.25, 10.0))                # doctest: +SKIP
>>> sens = gait_sensitivity(gait)                                  # doctest: +SKIP
>>> sens.derivative("margin", "k_N_per_m")                         # doctest: +SKIP
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from hexopt.compiled import LazyFunction, lazy_function
from hexopt.errors import ParameterError
from hexopt.maps.poincare import REDUCED, map_expressions, state_to_section_sym
from hexopt.model.dynamics import Model, recipe_of
from hexopt.model.dynamics import model as standard_model
from hexopt.params import Design, Params
from hexopt.results.records import DerivativeStatus, SensitivityDetails
from hexopt.transcription.periodic import condensed_expressions, condensed_symbols

__all__ = ["CONTRACT_RESULTS", "FIXED_POINT_RESULTS", "Sensitivity", "gait_sensitivity",
           "sensitivity_function", "sensitivity_numeric", "eigenvalue_derivatives",
           "with_entry", "RESULT_UNITS"]

#: The results of the ``sensitivity`` contract of solution.json.
CONTRACT_RESULTS = ("spectral_radius", "margin", "mean_speed", "stride_period")
#: Fixed-point coordinates, as results.
FIXED_POINT_RESULTS = ("fixed_point_v", "fixed_point_delta", "fixed_point_theta",
                       "fixed_point_omega")
#: Units of the results (the derivative's unit is this over the parameter's unit).
RESULT_UNITS = {"spectral_radius": "", "margin": "", "mean_speed": "m/s", "stride_period": "s",
                "fixed_point_v": "m/s", "fixed_point_delta": "rad", "fixed_point_theta": "rad",
                "fixed_point_omega": "rad/s", "abs_eigenvalue_1": "", "abs_eigenvalue_2": "",
                "abs_eigenvalue_3": "", "moment_cost": "N^2 m^2 s"}
#: Relative distance below which two eigenvalues count as one repeated eigenvalue.
REPEATED_TOL = 1e-7
#: Relative modulus difference below which two eigenvalues tie for the spectral radius.
TIE_TOL = 1e-9


# --- the symbolic system -------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def sensitivity_function(mdl: Model, formulation: str, grids: tuple) -> ca.Function:
    """``(z, p, e) -> (r, r_z, r_p, y, y_z, y_p)``: the gait equations and the outputs.

    Parameters
    ----------
    mdl : Model
    formulation : {"symmetric", "full"}
    grids : tuple of StanceGrid
        The formulation's stances (one for ``symmetric``, two for ``full``).

    Notes
    -----
    ``z`` and ``r`` are those of :func:`~hexopt.transcription.periodic.condensed_function`
    (the Newton system the gait solver solves): symmetric z = (theta0, xdot0, ydot0,
    thetadot0, T), full z = (xdot0, ydot0, thetadot0, T_L, T_R) with theta0 = 0.
    ``y`` = (v, delta, theta, omega, <v>, stride period, vec(B), moment cost) (16,), B the
    (v, delta, omega) block of the full-stride event-corrected Jacobian DP (column-major
    vec), the moment cost that of :func:`moment_cost_expression`.
    """
    symmetric = formulation == "symmetric"
    nz, ns = (4 if symmetric else 3), len(grids)
    z, p, e = condensed_symbols(mdl, formulation, grids)
    # expressions, not calls of the Newton and stride-map functions: CasADi differentiates
    # a call with all its outputs (their second derivatives too)
    r, nodes, _ = condensed_expressions(mdl, formulation, grids, z, p, e)
    head = ca.vertcat(*([0.0, 0.0] if symmetric else [0.0, 0.0, 0.0]))
    s0 = ca.vertcat(head, z[:nz])
    cost = moment_cost_expression(mdl, grids, s0, nodes, [z[nz + k] for k in range(ns)], p)
    if symmetric:
        cost = 2.0 * cost  # the right stance mirrors the left one: equal squared moments
    x = state_to_section_sym(s0)
    if symmetric:
        durations, stance_grids, sel = [z[4], z[4]], tuple(grids) * 2, [e, e]
    else:
        durations, stance_grids, sel = [z[3], z[4]], tuple(grids), [e[:3], e[3:]]
    # the stride map the gait's spectrum comes from (full_stride_function's expressions,
    # built on symbols, as its event correction differentiates in them, then substituted)
    xs, Ts = ca.MX.sym("x", 4), [ca.MX.sym("TL"), ca.MX.sym("TR")]
    stride = map_expressions(mdl, stance_grids, xs, Ts, p, sel)
    DP, end = ca.substitute([stride.DP, stride.ends[1]], [xs, *Ts], [x, *durations])
    period = durations[0] + durations[1]
    mean = ca.sqrt(end[0] ** 2 + end[1] ** 2) / period
    idx = list(REDUCED)
    B = DP[idx, idx]
    y = ca.vertcat(x, mean, period, ca.vec(B), cost)
    return ca.Function(f"gait_sensitivity_{formulation}", [z, p, e],
                       [r, ca.jacobian(r, z), ca.jacobian(r, p), y, ca.jacobian(y, z),
                        ca.jacobian(y, p)],
                       ["z", "p", "e"], ["r", "r_z", "r_p", "y", "y_z", "y_p"])


#: gcc flags of the sensitivity functions: their 16-18 MB of C take gcc -O0 about 40 s (-O1
#: had not finished after 4 minutes on the 24 MB of an earlier version); the -O0 code runs
#: at 0.06 s a call, the virtual machine at 0.29 s, with the same numbers.
FLAGS = ("-O0",)


@functools.lru_cache(maxsize=None)
def sensitivity_numeric(mdl: Model, formulation: str, grids: tuple) -> LazyFunction:
    """:func:`sensitivity_function` for numeric use: compiled in the background after its
    first call (its build and one call cost more than
    :data:`~hexopt.compiled.COMPILE_AFTER_S`), loaded from the cache in later runs.

    For the paper's model the library is keyed by its recipe (:func:`Model.recipe
    <hexopt.model.dynamics.Model.recipe>`), so a run that finds it cached neither builds
    the function (0.8 s) nor serializes it for a key (1 s).
    """
    return lazy_function(lambda: sensitivity_function(mdl, formulation, grids),
                         f"gait_sensitivity_{formulation}",
                         recipe_of(mdl, formulation, repr(tuple(grids))), FLAGS)


def simpson_weights(grid, hs) -> list:
    """Quadrature weights on the n + 1 nodes of a stance (touchdown node first).

    Composite Simpson on each run of equal intervals (before and after the kink node) with
    an even number of intervals, the trapezoidal rule otherwise: the rule of
    :func:`hexopt.design.objectives.quadrature_weights` (the moment objective), so that the
    moment cost here is the one the optimiser sees.
    """
    segments = [(0, grid.n)] + ([(grid.n, grid.n_after)] if grid.kink else [])
    w = [0.0] * (grid.n_intervals + 1)
    for start, m in segments:
        h = hs[start]
        if m % 2 == 0:
            coef, scale = [1.0] + [4.0 if j % 2 else 2.0 for j in range(1, m)] + [1.0], h / 3.0
        else:
            coef, scale = [1.0] + [2.0] * (m - 1) + [1.0], h / 2.0
        for j, c in enumerate(coef):
            w[start + j] = w[start + j] + c * scale
    return w


def moment_cost_expression(mdl: Model, grids, s0, nodes, durations, p):
    """Integral of the summed squared coxa-femur moments over the stances [N^2 m^2 s].

    Parameters
    ----------
    grids : sequence of StanceGrid
    s0 : MX (6,)
        Touchdown state of the first stance.
    nodes : MX (6, total intervals)
        The states at every interval end, stances side by side
        (:func:`~hexopt.transcription.periodic.condensed_function`'s ``nodes``).
    durations : list of MX
    p : MX
        The joints are its ``c*`` entries: this is where they enter.
    """
    cost, col, start, sigma = 0.0, 0, s0, 1.0
    for grid, T in zip(grids, durations):
        n = grid.n_intervals
        nk = nodes[:, col:col + n]
        taus, hs = grid.taus_and_steps(T, mdl.omega(p))
        times = ca.horzcat(0.0, *[t + h for t, h in zip(taus, hs)])
        Mj = mdl.outputs.map(n + 1)(ca.horzcat(start, nk), times, start[:3], sigma, p)[4]
        sq = ca.sum1(Mj * Mj)
        cost = cost + sum(wi * sq[i] for i, wi in enumerate(simpson_weights(grid, hs)))
        col, start, sigma = col + n, nk[:, -1], -sigma
    return cost


# --- eigenvalue perturbation ---------------------------------------------------------------
def eigenvalue_derivatives(B, dB):
    """Eigenvalues of ``B`` and the derivatives of each eigenvalue and of its modulus.

    Parameters
    ----------
    B : ndarray, shape (n, n)
    dB : ndarray, shape (n, n, P)
        Derivatives of ``B`` with respect to P parameters.

    Returns
    -------
    lam : ndarray of complex, shape (n,)
        Sorted by decreasing modulus (stable sort, as :func:`hexopt.maps.stability.spectrum`).
    dlam : ndarray of complex, shape (n, P)
        u_k^H dB v_k / (u_k^H v_k); NaN rows for repeated eigenvalues.
    dabs : ndarray, shape (n, P)
        d|lambda_k| = Re(conj(lambda_k) dlambda_k) / |lambda_k|.
    status : list of DerivativeStatus
        REPEATED where another eigenvalue lies within ``REPEATED_TOL`` (relative to
        max(1, |lambda|)) or whose left and right eigenvectors are numerically orthogonal.
    """
    B = np.asarray(B, float)
    lam, V = np.linalg.eig(B)
    order = np.argsort(-np.abs(lam), kind="stable")
    lam, V = lam[order], V[:, order]
    n = len(lam)
    status = []
    for k in range(n):
        gap = min((abs(lam[k] - lam[j]) for j in range(n) if j != k), default=np.inf)
        status.append(DerivativeStatus.REPEATED if gap < REPEATED_TOL * max(1.0, abs(lam[k]))
                      else DerivativeStatus.EXACT)
    # left eigenvectors u_k (B^H u_k = conj(lambda_k) u_k), matched by eigenvalue, so that a
    # simple eigenvalue keeps its derivative next to a defective pair
    mu, U = np.linalg.eig(B.conj().T)
    P = dB.shape[2]
    dlam = np.full((n, P), np.nan + 0j)
    dabs = np.full((n, P), np.nan)
    for k in range(n):
        if status[k] is not DerivativeStatus.EXACT:
            continue
        u, v = U[:, int(np.argmin(np.abs(np.conj(mu) - lam[k])))], V[:, k]
        uv = np.vdot(u, v)
        if abs(uv) < 1e-12 * np.linalg.norm(u) * np.linalg.norm(v):
            status[k] = DerivativeStatus.REPEATED  # numerically defective
            continue
        dlam[k] = np.einsum("i,ijp,j->p", np.conj(u), dB, v) / uv
        dabs[k] = np.real(np.conj(lam[k]) * dlam[k]) / abs(lam[k]) if abs(lam[k]) > 0 else np.nan
    return lam, dlam, dabs, status


def _spectral_radius(lam, dabs, status):
    """(rho, d rho, status, one-sided (at p-, at p+) or None) from the eigenvalues."""
    mods = np.abs(lam)
    rho = float(mods.max())
    top = [k for k in range(len(lam)) if mods[k] >= rho * (1 - TIE_TOL)]
    if any(status[k] is DerivativeStatus.REPEATED for k in top):
        return rho, np.full(dabs.shape[1], np.nan), DerivativeStatus.REPEATED, None
    # one complex-conjugate pair is one modulus, differentiable
    pair = len(top) == 2 and abs(lam[top[0]] - np.conj(lam[top[1]])) \
        < 1e-12 * max(1.0, rho) and abs(lam[top[0]].imag) > 0
    if len(top) == 1 or pair:
        return rho, dabs[top[0]].copy(), DerivativeStatus.EXACT, None
    tied = dabs[top]
    return rho, np.full(dabs.shape[1], np.nan), DerivativeStatus.TIED, \
        (tied.min(axis=0), tied.max(axis=0))


# --- the result ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Sensitivity:
    """Derivatives of a gait's results with respect to the parameter entries.

    Attributes
    ----------
    parameters : tuple of str
        Entry names of p (:attr:`hexopt.params.ParamLayout.names`), in order.
    p : ndarray, shape (P,)
        Their values [SI].
    values : dict
        Result name -> value (SI; see :data:`RESULT_UNITS`).
    derivatives : dict
        Result name -> ndarray (P,) of d result / d p_j [result unit / parameter unit];
        NaN where undefined (see ``status``).
    status : dict
        Result name -> :class:`~hexopt.results.records.DerivativeStatus`.
    one_sided : dict
        For a ``TIED`` spectral radius (and margin): result -> (derivative for decreasing
        p, for increasing p), ndarrays (P,).
    eigenvalues : ndarray of complex, shape (3,)
        The nontrivial eigenvalues, by decreasing modulus.
    eigenvalue_derivatives : ndarray of complex, shape (3, P)
    dz_dp : ndarray, shape (5, P)
        Derivatives of the shooting unknowns (touchdown state entries, stance durations).
    message : str
    """

    parameters: tuple
    p: np.ndarray
    values: dict
    derivatives: dict
    status: dict
    one_sided: dict = field(default_factory=dict)
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    eigenvalue_derivatives: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), complex))
    dz_dp: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    message: str = ""

    @property
    def results(self) -> tuple:
        return tuple(self.derivatives)

    def derivative(self, result: str, parameter: str) -> float:
        """d result / d parameter [SI]."""
        return float(self.derivatives[result][self.parameters.index(parameter)])

    def elasticities(self, result: str) -> np.ndarray:
        """d ln y / d ln p = (p / y) dy/dp, shape (P,); NaN where p = 0 or y = 0."""
        y = self.values[result]
        with np.errstate(divide="ignore", invalid="ignore"):
            out = self.p * self.derivatives[result] / y
        out[(self.p == 0.0) | (y == 0.0)] = np.nan
        return out

    def elasticity(self, result: str, parameter: str) -> float:
        return float(self.elasticities(result)[self.parameters.index(parameter)])

    def ranked(self, result: str, by: str = "elasticity", top: int | None = None) -> list:
        """``[(parameter, derivative, elasticity), ...]`` by decreasing |elasticity|
        (``by="elasticity"``, NaN last) or |derivative| (``by="raw"``)."""
        d, el = self.derivatives[result], self.elasticities(result)
        key = np.abs(el if by == "elasticity" else d)
        key = np.where(np.isnan(key), -1.0, key)
        order = np.argsort(-key, kind="stable")[:top]
        return [(self.parameters[j], float(d[j]), float(el[j])) for j in order]

    def contract(self) -> dict:
        """The gait's ``sensitivity`` entry of ``solution.json``: result -> parameter ->
        derivative [SI] (NaN, written as null, where undefined)."""
        return {r: dict(zip(self.parameters, map(float, d))) for r, d in self.derivatives.items()}

    def details(self) -> SensitivityDetails:
        """The gait's ``sensitivity_details`` entry of ``solution.json``."""
        names = self.parameters
        as_map = lambda arr: {n: float(a) for n, a in zip(names, arr)}
        return SensitivityDetails(
            elasticity={r: as_map(self.elasticities(r)) for r in self.derivatives},
            values={r: float(v) for r, v in self.values.items()},
            status={r: s for r, s in self.status.items()},
            one_sided={r: {"decreasing": as_map(lo), "increasing": as_map(hi)}
                       for r, (lo, hi) in self.one_sided.items()},
            units={r: RESULT_UNITS[r] for r in self.derivatives},
            message=self.message)


def _unknowns(gait):
    """Shooting unknowns z of the gait's formulation (see :func:`sensitivity_function`)."""
    from hexopt.sim.simulator import section_to_state
    s0 = section_to_state(np.asarray(gait.fixed_point, float))
    T = np.asarray(gait.stance_durations, float)
    return np.r_[s0[2:6], T[0]] if gait.symmetric else np.r_[s0[3:6], T[0], T[1]]


def gait_sensitivity(gait, model: Model | None = None) -> Sensitivity:
    """Exact derivatives of ``gait``'s results with respect to every parameter entry.

    Parameters
    ----------
    gait : Gait
        A solved gait (``success`` True, with its grids).
    model : Model, optional
        The model the gait was solved with (default the paper's for ``gait.params``).

    Returns
    -------
    Sensitivity

    Raises
    ------
    ValueError
        If the gait was not found, or its shooting Jacobian is singular (a fold of the
        gait's own formulation: the fixed point has no derivative there).
    """
    if not gait.success or not gait.grids:
        raise ValueError("sensitivities need a solved gait (success and grids)")
    mdl = model if model is not None else standard_model(gait.params)
    layout = mdl.layout
    p = layout.pack(gait.params, gait.design)
    form = "symmetric" if gait.symmetric else "full"
    grids = tuple(gait.grids[:1] if gait.symmetric else gait.grids[:2])
    e = np.zeros(3 * len(grids))
    for k, leg in enumerate(gait.liftoff_legs[:len(grids)]):
        e[3 * k + (leg - 1) % 3] = 1.0
    z = _unknowns(gait)
    fn = sensitivity_numeric(mdl, form, grids)
    r, r_z, r_p, y, y_z, y_p = (np.asarray(v) for v in fn(z, p, e))
    cond = np.linalg.cond(r_z)
    if not np.isfinite(cond) or cond > 1e14:
        raise ValueError(f"the shooting Jacobian is singular (condition {cond:.2e}): the "
                         "fixed point has no derivative here (a fold of the branch)")
    dz = -np.linalg.solve(r_z, r_p)
    dy = y_z @ dz + y_p
    y = y.ravel()
    names = layout.names
    values, derivs, status = {}, {}, {}
    for i, name in enumerate(FIXED_POINT_RESULTS):
        values[name], derivs[name] = float(y[i]), dy[i]
    values["mean_speed"], derivs["mean_speed"] = float(y[4]), dy[4]
    values["stride_period"], derivs["stride_period"] = float(y[5]), dy[5]
    values["moment_cost"], derivs["moment_cost"] = float(y[15]), dy[15]
    B = y[6:15].reshape(3, 3, order="F")
    dB = dy[6:15].reshape(3, 3, -1, order="F")
    lam, dlam, dabs, est = eigenvalue_derivatives(B, dB)
    for k in range(3):
        name = f"abs_eigenvalue_{k + 1}"
        values[name], derivs[name], status[name] = float(abs(lam[k])), dabs[k], est[k]
    rho, drho, rst, one = _spectral_radius(lam, dabs, est)
    values["spectral_radius"], derivs["spectral_radius"], status["spectral_radius"] = rho, drho, rst
    values["margin"], derivs["margin"], status["margin"] = 1.0 - rho, -drho, rst
    one_sided = {}
    if one is not None:
        one_sided["spectral_radius"] = one
        one_sided["margin"] = (-one[1], -one[0])
    for name in values:
        status.setdefault(name, DerivativeStatus.EXACT)
    notes = [f"{n}: {s.value}" for n, s in status.items() if s is not DerivativeStatus.EXACT]
    message = "exact derivatives (implicit function theorem, eigenvalue perturbation)" + \
        (f"; undefined: {', '.join(notes)}" if notes else "")
    order = list(CONTRACT_RESULTS) + [n for n in values if n not in CONTRACT_RESULTS]
    return Sensitivity(names, p, {n: values[n] for n in order}, {n: derivs[n] for n in order},
                       {n: status[n] for n in order}, one_sided, lam, dlam, dz, message)


# --- parameters by entry name --------------------------------------------------------------
def with_entry(params: Params, design: Design, entry: str, value: float):
    """``(params, design)`` with one layout entry set to ``value`` [SI].

    Only the entries a field of :class:`Params` or :class:`Design` holds alone:
    ``V_des``, ``f_hz``, ``m_kg``, ``I_kg_m2``, ``k_N_per_m``, ``b*_e*`` (the design's feet),
    ``A*_*``, ``c*_e*``, and ``d_shift*`` when ``design.l_follows_shift`` is False (else the
    hip shift also moves ``d_shift_l*``).  The validation of Params applies (a single
    fore-aft amplitude of an odd harmonic breaks the impulse balance and is refused).

    Raises
    ------
    ParameterError
        For an entry no single field holds.
    """
    value = float(value)
    scalar_params = {"m_kg": "m", "I_kg_m2": "I", "k_N_per_m": "k"}
    if entry == "V_des":
        return params, replace(design, V_des=value)
    if entry == "f_hz":
        return params, replace(design, f_hz=value)
    if entry in scalar_params:
        return params.with_(**{scalar_params[entry]: value}), design
    mat = re.fullmatch(r"([bAc])([1-3])_(e1|e2|x|y)", entry)
    if mat:
        kind, leg, ax = mat.group(1), int(mat.group(2)) - 1, mat.group(3)
        col = 0 if ax in ("e1", "x") else 1
        src = {"b": design.feet_of(params), "A": params.amplitudes, "c": params.joints}[kind]
        rows = [list(r) for r in src]
        rows[leg][col] = value
        if kind == "b":
            return params, replace(design, feet=tuple(map(tuple, rows)))
        return params.with_(**{"amplitudes" if kind == "A" else "joints": tuple(map(tuple, rows))}), design
    mat = re.fullmatch(r"d_shift([1-3])", entry)
    if mat and not design.l_follows_shift:
        shift = list(design.d_shift)
        shift[int(mat.group(1)) - 1] = value
        return params, replace(design, d_shift=tuple(shift))
    raise ParameterError("entry", entry, "an entry that one field of Params or Design holds "
                         "alone (d_shift_l* never; d_shift* only with l_follows_shift False)")
