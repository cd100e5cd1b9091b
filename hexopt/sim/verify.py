"""Independent check of a periodic gait with an event-detecting adaptive simulation.

Two interchangeable simulators do the check, both independent of the transcription
(fixed-step RK4 with the guard as an equation); they differ only in speed:

``scipy``     :class:`hexopt.sim.simulator.Simulator`: ``solve_ivp`` (DOP853, rtol 1e-12,
              atol 1e-14) with terminal events; the reference, about 0.5 s per check.
``compiled``  :class:`CompiledSimulator`: the same scheme (Dormand-Prince 8(5,3) with
              scipy's coefficients and step-size control) written in C around the model's
              CasADi right-hand side and forces, compiled with gcc.  Liftoff is the first
              downward zero crossing of a force after touchdown, located by regula falsi
              (Illinois) on the length of a fresh DOP853 step from the last accepted point,
              so the event state carries the integrator's own accuracy.  About 1 ms per
              check with the finite-difference Jacobian.

``method="auto"`` (the default) uses ``compiled`` where a C compiler is available.
"""

from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexopt import compiled
from hexopt.model.dynamics import Model
from hexopt.sim.simulator import Simulator, Stance, section_to_state, state_to_section

#: Relative step of the central finite differences, per section coordinate.
FD_STEP = 1e-5
METHODS = ("auto", "compiled", "scipy")


def section_map(sim, x):
    """One full stride of the simulator in section coordinates; also the stances."""
    stances = sim.run(section_to_state(x), strides=1)
    return state_to_section(stances[-1].s1), stances


def verify_gait(sim: Simulator, x, stance_durations, liftoff_legs, DP, fd=True, tol=1e-6,
                method="auto", stances=None):
    """Compare a gait found by the NLP with an independent simulation from its fixed point.

    Parameters
    ----------
    sim : Simulator
        Gives the model, design and tolerances (also for ``method="compiled"``).
    x : ndarray, shape (4,)
        Fixed point (v, delta, theta, omega).
    stance_durations : sequence of 2 floats [s]
    liftoff_legs : sequence of 2 ints (1-6)
    DP : ndarray, shape (4, 4)
        Exact Jacobian to compare with finite differences.
    fd : bool
        Compute the central finite-difference Jacobian (8 more strides).
    tol : float
        Pass threshold on the return error and on the Jacobian difference.
    method : {"auto", "compiled", "scipy"}
        Simulator of the check (module docstring).
    stances : list of Stance, optional
        The stride from ``x`` already simulated by the same method (saves one stride).

    Returns
    -------
    dict
        ``passed``, ``return_error`` (max over v, delta, omega of |P(x) - x| / max(1, |x|),
        P from the simulation), ``liftoff_legs``, ``stance_durations_s``,
        ``duration_error_s``, ``legs_match``, ``jacobian_fd_error`` (max abs difference,
        or None), ``method``, ``message``.
    """
    runner, used = _runner(sim, method)
    x = np.asarray(x, float)
    if stances is None:
        x1, stances = section_map(runner, x)
    else:
        x1 = state_to_section(stances[-1].s1)
    legs = [st.liftoff_leg for st in stances]
    durations = [st.duration for st in stances]
    # relative to max(1, |x_j|): v ~ 0.3 m/s and delta ~ 0.1 rad are compared absolutely,
    # omega (up to ~5 rad/s) relatively
    err = np.abs(x1 - x) / np.maximum(1.0, np.abs(x))
    err[2] = 0.0  # heading may drift (circling); compared through DP's structure instead
    ret_err = float(np.max(err))
    dur_err = float(np.max(np.abs(np.subtract(durations, stance_durations))))
    legs_match = list(legs) == list(liftoff_legs)
    jac_err = None
    if fd:
        J = np.empty((4, 4))
        for j in range(4):
            h = FD_STEP * max(1.0, abs(x[j])) if j != 0 else FD_STEP * x[0]
            e = np.zeros(4)
            e[j] = h
            xp, _ = section_map(runner, x + e)
            xm, _ = section_map(runner, x - e)
            d = xp - xm
            d[1] = (d[1] + np.pi) % (2 * np.pi) - np.pi
            J[:, j] = d / (2 * h)
        jac_err = float(np.max(np.abs(J - np.asarray(DP))))
    passed = legs_match and ret_err < tol and dur_err < tol and (jac_err is None or jac_err < 1e3 * tol)
    problems = []
    if not legs_match:
        problems.append(f"simulation lifts legs {legs}, NLP {list(liftoff_legs)}")
    if ret_err >= tol:
        problems.append(f"return error {ret_err:.2e} >= {tol:g}")
    if dur_err >= tol:
        problems.append(f"stance durations differ by {dur_err:.2e} s")
    if jac_err is not None and jac_err >= 1e3 * tol:
        problems.append(f"finite-difference Jacobian differs by {jac_err:.2e}")
    return {"passed": passed, "return_error": ret_err, "liftoff_legs": legs,
            "stance_durations_s": durations, "duration_error_s": dur_err,
            "legs_match": legs_match, "jacobian_fd_error": jac_err, "method": used,
            "message": "; ".join(problems) or "simulation reproduces the gait"}


def _runner(sim, method):
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: one of {METHODS}")
    if isinstance(sim, CompiledSimulator):
        return sim, "compiled"
    if method == "scipy":
        return sim, "scipy"
    fast = compiled_simulator(sim)
    if fast is None:
        if method == "compiled":
            raise RuntimeError("no compiled simulator: C compiler missing or disabled "
                               "(HEXOPT_COMPILE=0); use method='scipy'")
        return sim, "scipy"
    return fast, "compiled"


# --- the compiled simulator --------------------------------------------------------------

def compiled_simulator(sim: Simulator) -> "CompiledSimulator | None":
    """The C twin of ``sim`` (same model, design, tolerances), or None.

    None without a compiler, and for a simulator the C code would not reproduce: a
    subclass with its own ``stance``, or a model whose functions are not
    ``(s[6], tau, td[3], sigma, p[layout.size]) -> sdot[6] / F[3]``.  A :class:`Model`
    with custom physics or parameters (``Model.standard`` False) is also left to the
    scipy reference simulator, so no C code is compiled per user model.
    """
    if type(sim).stance is not Simulator.stance or type(sim).run is not Simulator.run:
        return None
    mdl = sim.model
    if sim._rhs is not mdl.rhs or sim._forces is not mdl.forces or not _standard(mdl):
        return None
    lib = _library(mdl)
    return None if lib is None else CompiledSimulator(sim, lib)


def _standard(mdl) -> bool:
    """Whether the C integrator reproduces ``mdl``: the signature of ``Model.rhs`` and
    ``Model.forces`` with ``p`` of ``mdl.layout.size``, and no custom ``Model`` physics."""
    if isinstance(mdl, Model) and not mdl.standard:
        return False
    try:
        shapes = [(6, 1), (1, 1), (3, 1), (1, 1), (mdl.layout.size, 1)]
        return all(fn.n_in() == 5 and fn.n_out() >= 1 and fn.is_a("SXFunction")
                   and [fn.size_in(i) for i in range(5)] == shapes
                   for fn in (mdl.rhs, mdl.forces)) \
            and mdl.rhs.size_out(0) == (6, 1) and mdl.forces.size_out(0) == (3, 1)
    except AttributeError:
        return False


class CompiledSimulator:
    """Event-detecting DOP853 simulation in C; the interface of :class:`Simulator`.

    Parameters
    ----------
    sim : Simulator
        Model, design, tolerances and stance limits to mirror.
    lib : ctypes.CDLL
        From :func:`compiled_simulator`.
    """

    def __init__(self, sim: Simulator, lib):
        self.params, self.design, self.model = sim.params, sim.design, sim.model
        self.p = np.ascontiguousarray(sim.p, float)
        self.half, self.tmax = sim.half, sim.tmax
        self.rtol, self.atol, self.touch_tol = sim.rtol, sim.atol, sim.touch_tol
        self._lib = lib
        self._s0, self._s1 = np.zeros(6), np.zeros(6)
        self._out = np.zeros(2)
        self._leg, self._nfev = ctypes.c_int(0), ctypes.c_long(0)
        #: right-hand-side evaluations so far (work counter, as solve_ivp's nfev)
        self.nfev = 0

    def stance(self, s0, sigma, t0=0.0, samples=0, min_tau=1e-9):
        """One stance from touchdown state ``s0`` until the first liftoff.

        As :meth:`Simulator.stance`; with ``samples`` > 0 the states at that many times
        evenly spaced over the stance are integrated again, without events, each step
        ending on a sample time (:meth:`states`).
        """
        self._s0[:] = s0
        dp = ctypes.POINTER(ctypes.c_double)
        status = self._lib.hx_stance(
            self._s0.ctypes.data_as(dp), ctypes.c_double(sigma), self.p.ctypes.data_as(dp),
            ctypes.c_double(self.half), ctypes.c_double(self.tmax), ctypes.c_double(self.rtol),
            ctypes.c_double(self.atol), ctypes.c_double(min_tau), ctypes.c_double(self.touch_tol),
            self._s1.ctypes.data_as(dp), self._out.ctypes.data_as(dp),
            ctypes.byref(self._leg), ctypes.byref(self._nfev))
        self.nfev += self._nfev.value
        if status == 1:
            raise RuntimeError(f"no liftoff within {self.tmax:.4g} s of touchdown")
        if status != 0:
            raise RuntimeError("compiled simulator: step size underflow")
        leg = self._leg.value
        stance = Stance(int(sigma), t0, float(self._out[0]), leg + 1 + (0 if sigma > 0 else 3),
                        np.array(s0, float), self._s1.copy())
        if samples:
            ts = np.linspace(0.0, stance.duration, samples)
            stance.t, stance.s = t0 + ts, self.states(s0, sigma, ts)
        return stance

    def states(self, s0, sigma, taus):
        """States at stance times ``taus`` [s] (ascending, from 0 to at most the stance's
        end) of the stance from touchdown state ``s0``, shape (len(taus), 6)."""
        s0 = np.ascontiguousarray(s0, float)
        ts = np.ascontiguousarray(taus, float)
        Y = np.zeros((ts.size, 6))
        dp = ctypes.POINTER(ctypes.c_double)
        status = self._lib.hx_states(
            s0.ctypes.data_as(dp), ctypes.c_double(sigma), self.p.ctypes.data_as(dp),
            ctypes.c_double(self.half), ctypes.c_double(self.rtol), ctypes.c_double(self.atol),
            ts.ctypes.data_as(dp), ctypes.c_long(ts.size), Y.ctypes.data_as(dp),
            ctypes.byref(self._nfev))
        self.nfev += self._nfev.value
        if status != 0:
            raise RuntimeError("compiled simulator: step size underflow")
        return Y

    def run(self, s0, strides=1, samples=0, perturb=None):
        """``strides`` full strides from left touchdown, as :meth:`Simulator.run`."""
        if perturb is None and not samples:
            arr = self.run_arrays(s0, strides)
            out, t = [], 0.0
            for n in range(len(arr.durations)):
                s1 = arr.touchdown_states[n + 1] if n + 1 < len(arr.durations) else arr.final_state
                out.append(Stance(1 if n % 2 == 0 else -1, t, float(arr.durations[n]),
                                  int(arr.liftoff_legs[n]), arr.touchdown_states[n].copy(),
                                  np.array(s1, float)))
                t = t + out[-1].duration
            return out
        out, s, t = [], np.asarray(s0, float), 0.0
        for k in range(strides):
            if perturb is not None:
                s = np.asarray(perturb(k, s.copy()), float)
            for sigma in (1, -1):
                st = self.stance(s, sigma, t, samples)
                out.append(st)
                s, t = st.s1, t + st.duration
        return out

    def run_arrays(self, s0, strides: int) -> "StrideArrays":
        """``strides`` strides from left touchdown state ``s0`` in one C call, as arrays.

        Every stance is computed exactly as by :meth:`stance` (the same C function, the
        same doubles handed on), without a Python round trip per stance.

        Parameters
        ----------
        s0 : array_like, shape (6,)
            Left touchdown state.
        strides : int
            Full strides (left then right stance) to simulate.

        Returns
        -------
        StrideArrays
            Touchdown states, shape (2 strides, 6), durations [s] and lifting legs (1-6)
            of the ``2 strides`` stances, left first, and the state after the last one.

        Raises
        ------
        RuntimeError
            A stance with no liftoff within ``tmax`` (the messages of :meth:`stance`).
        """
        n = 2 * int(strides)
        S0, dur = np.zeros((max(n, 1), 6)), np.zeros(max(n, 1))
        legs = np.zeros(max(n, 1), dtype=np.intc)
        end = np.zeros(6)
        s = np.ascontiguousarray(s0, float)
        done = ctypes.c_long(0)
        dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
        status = self._lib.hx_run(
            s.ctypes.data_as(dp), ctypes.c_long(int(strides)), self.p.ctypes.data_as(dp),
            ctypes.c_double(self.half), ctypes.c_double(self.tmax), ctypes.c_double(self.rtol),
            ctypes.c_double(self.atol), ctypes.c_double(1e-9), ctypes.c_double(self.touch_tol),
            S0.ctypes.data_as(dp), dur.ctypes.data_as(dp), legs.ctypes.data_as(ip),
            end.ctypes.data_as(dp), ctypes.byref(done), ctypes.byref(self._nfev))
        self.nfev += self._nfev.value
        if status == 1:
            raise RuntimeError(f"no liftoff within {self.tmax:.4g} s of touchdown")
        if status != 0:
            raise RuntimeError("compiled simulator: step size underflow")
        right = np.arange(n) % 2 == 1
        return StrideArrays(S0[:n], dur[:n], legs[:n].astype(int) + 1 + 3 * right, end)


@dataclass(frozen=True)
class StrideArrays:
    """Stances of a run of whole strides (:meth:`CompiledSimulator.run_arrays`).

    Attributes
    ----------
    touchdown_states : ndarray, shape (2 k, 6)
        State at each touchdown, left stances at even rows.
    durations : ndarray, shape (2 k,)
        Stance durations [s].
    liftoff_legs : ndarray of int, shape (2 k,)
        Lifting leg of each stance, 1-6 as in the paper.
    final_state : ndarray, shape (6,)
        State at the last liftoff (the next left touchdown).
    """

    touchdown_states: np.ndarray
    durations: np.ndarray
    liftoff_legs: np.ndarray
    final_state: np.ndarray


#: gcc flags of the C integrator: -O3 runs a 1500-stride chaotic run 6 % faster than -O2
#: with bit-identical stances (no -march: FMA contraction would change the last bits
#: from one machine to another).
INTEGRATOR_FLAGS = ("-O3",)


@functools.lru_cache(maxsize=None)
def _library(mdl):
    """The compiled DOP853 stance integrator of ``mdl`` (ctypes), or None."""
    if not compiled.enabled():
        return None
    # keyed without generating the source: the coefficients' module imports all of
    # scipy.integrate (and scipy.optimize with it), half a second a process
    import scipy
    key = compiled._key(compiled.function_key([mdl.rhs, mdl.forces]), _DRIVER,
                        scipy.__version__, "hx_dop853", *INTEGRATOR_FLAGS)

    def source():
        try:
            return _integrator_source(mdl)
        except ImportError:  # scipy moved its DOP853 coefficients: use the scipy simulator
            return None

    if not compiled.is_cached("hx_dop853", key) and source() is None:
        return None
    path = compiled.compile_source(None, "hx_dop853", INTEGRATOR_FLAGS, key=key,
                                   make_source=source)
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    compiled.mark_used(path)
    lib.hx_stance.restype = ctypes.c_int
    lib.hx_run.restype = ctypes.c_int
    lib.hx_states.restype = ctypes.c_int
    return lib


def _c_array(values):
    return "{" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "}"


def _integrator_source(mdl) -> str:
    """C source: the model's rhs and forces (CasADi codegen) plus the DOP853 driver."""
    from scipy.integrate._ivp import dop853_coefficients as dc  # coefficients only

    rhs = ca.Function("hx_rhs", mdl.rhs.sx_in(), mdl.rhs.call(mdl.rhs.sx_in()), {"cse": True})
    frc = ca.Function("hx_forces", mdl.forces.sx_in(), mdl.forces.call(mdl.forces.sx_in()),
                      {"cse": True})
    ns = dc.N_STAGES
    sizes = {
        "RHS_ARG": rhs.sz_arg(), "RHS_RES": rhs.sz_res(), "RHS_IW": max(1, rhs.sz_iw()),
        "RHS_W": max(1, rhs.sz_w()), "FRC_ARG": frc.sz_arg(), "FRC_RES": frc.sz_res(),
        "FRC_IW": max(1, frc.sz_iw()), "FRC_W": max(1, frc.sz_w()), "NS": ns,
    }
    head = "\n".join(f"#define {k} {v}" for k, v in sizes.items())
    coef = (f"static const double RK_A[{ns}][{ns}] = {_c_array(dc.A[:ns, :ns])};\n"
            f"static const double RK_B[{ns}] = {_c_array(dc.B)};\n"
            f"static const double RK_C[{ns}] = {_c_array(dc.C[:ns])};\n"
            f"static const double RK_E3[{ns + 1}] = {_c_array(dc.E3)};\n"
            f"static const double RK_E5[{ns + 1}] = {_c_array(dc.E5)};\n")
    return compiled.generate_c([rhs, frc], "hx_dop853_gen") + "\n" + head + "\n" + coef + _DRIVER


_DRIVER = r"""
#include <float.h>
#define NX 6

typedef struct {
  const double *td, *p;
  double sigma, min_tau;
  long nfev;
} hx_ctx;

static void hx_f(hx_ctx *c, double t, const double *y, double *dy) {
  const casadi_real *arg[RHS_ARG]; casadi_real *res[RHS_RES];
  casadi_int iw[RHS_IW]; casadi_real w[RHS_W];
  arg[0] = y; arg[1] = &t; arg[2] = c->td; arg[3] = &c->sigma; arg[4] = c->p; res[0] = dy;
  hx_rhs(arg, res, iw, w, 0);
  c->nfev++;
}

static void hx_g(hx_ctx *c, double t, const double *y, double *F) {
  const casadi_real *arg[FRC_ARG]; casadi_real *res[FRC_RES];
  casadi_int iw[FRC_IW]; casadi_real w[FRC_W];
  arg[0] = y; arg[1] = &t; arg[2] = c->td; arg[3] = &c->sigma; arg[4] = c->p; res[0] = F;
  hx_forces(arg, res, iw, w, 0);
  if (t < c->min_tau) { F[0] = F[1] = F[2] = 1.0; }  /* the touchdown zero is no event */
}

static double hx_rms(const double *v) {
  double s = 0; for (int i = 0; i < NX; i++) s += v[i] * v[i];
  return sqrt(s / NX);
}

/* The stages of one DOP853 step of length h from (t, y) with f = f(t, y): the stage
   slopes K[0..NS) and the new state y_new, without the slope there (the event search
   needs only the state). */
static void hx_stages(hx_ctx *c, double t, const double *y, const double *f, double h,
                      double K[NS + 1][NX], double *y_new) {
  double yt[NX];
  for (int i = 0; i < NX; i++) K[0][i] = f[i];
  for (int s = 1; s < NS; s++) {
    for (int i = 0; i < NX; i++) {
      double d = 0; for (int j = 0; j < s; j++) d += RK_A[s][j] * K[j][i];
      yt[i] = y[i] + h * d;
    }
    hx_f(c, t + RK_C[s] * h, yt, K[s]);
  }
  for (int i = 0; i < NX; i++) {
    double d = 0; for (int j = 0; j < NS; j++) d += RK_B[j] * K[j][i];
    y_new[i] = y[i] + h * d;
  }
}

/* One DOP853 step: the stages and the slope f_new = f(t + h, y_new), which the error
   estimate (K[NS]) and the next step use. */
static void hx_step(hx_ctx *c, double t, const double *y, const double *f, double h,
                    double K[NS + 1][NX], double *y_new, double *f_new) {
  hx_stages(c, t, y, f, h, K, y_new);
  hx_f(c, t + h, y_new, f_new);
  for (int i = 0; i < NX; i++) K[NS][i] = f_new[i];
}

static double hx_err(double K[NS + 1][NX], double h, const double *y, const double *y_new,
                     double rtol, double atol) {
  double e5 = 0, e3 = 0;
  for (int i = 0; i < NX; i++) {
    double sc = atol + fmax(fabs(y[i]), fabs(y_new[i])) * rtol, a = 0, b = 0;
    for (int j = 0; j <= NS; j++) { a += RK_E5[j] * K[j][i]; b += RK_E3[j] * K[j][i]; }
    a /= sc; b /= sc; e5 += a * a; e3 += b * b;
  }
  if (e5 == 0 && e3 == 0) return 0;
  return fabs(h) * e5 / sqrt((e5 + 0.01 * e3) * NX);
}

/* Hairer's initial step, as scipy's select_initial_step (order 7). */
static double hx_h0(hx_ctx *c, double t0, const double *y0, const double *f0, double t1,
                    double rtol, double atol) {
  double sc[NX], v[NX], y1[NX], f1[NX], L = t1 - t0, h0, h1, d0, d1, d2;
  if (L <= 0) return 0;
  for (int i = 0; i < NX; i++) sc[i] = atol + fabs(y0[i]) * rtol;
  for (int i = 0; i < NX; i++) v[i] = y0[i] / sc[i];
  d0 = hx_rms(v);
  for (int i = 0; i < NX; i++) v[i] = f0[i] / sc[i];
  d1 = hx_rms(v);
  h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
  if (h0 > L) h0 = L;
  for (int i = 0; i < NX; i++) y1[i] = y0[i] + h0 * f0[i];
  hx_f(c, t0 + h0, y1, f1);
  for (int i = 0; i < NX; i++) v[i] = (f1[i] - f0[i]) / sc[i];
  d2 = hx_rms(v) / h0;
  if (d1 <= 1e-15 && d2 <= 1e-15) h1 = fmax(1e-6, h0 * 1e-3);
  else h1 = pow(0.01 / fmax(d1, d2), 1.0 / 8.0);
  return fmin(fmin(100 * h0, h1), L);
}

/* Root in (0, h] of phi(u) = F_leg after a DOP853 step of length u from (t, y):
   regula falsi with the Illinois modification; phi(0) = g0 >= 0 >= phi(h) = g1, y_h the
   state after the whole step.  y_out gets the state at the returned point (the step there
   is not taken again: the same operations would give the same doubles). */
static double hx_event(hx_ctx *c, double t, const double *y, const double *f, double h,
                       int leg, double g0, double g1, double K[NS + 1][NX],
                       const double *y_h, double *y_out) {
  double a = 0, b = h, fa = g0, fb = g1, yn[NX], F[3];
  int side = 0;
  for (int i = 0; i < NX; i++) y_out[i] = y_h[i];
  for (int it = 0; it < 200; it++) {
    if (b - a <= 4 * DBL_EPSILON * (t + b)) break;
    double u = (fa - fb) != 0 ? b - fb * (b - a) / (fb - fa) : 0.5 * (a + b);
    if (!(u > a && u < b)) u = 0.5 * (a + b);
    double fu;
    if (t + u < c->min_tau) fu = 1.0;  /* what hx_g returns there: no step needed */
    else { hx_stages(c, t, y, f, u, K, yn); hx_g(c, t + u, yn, F); fu = F[leg]; }
    if (fu == 0) { for (int i = 0; i < NX; i++) y_out[i] = yn[i]; return u; }
    if (fu > 0) { a = u; fa = fu; if (side == -1) fb *= 0.5; side = -1; }
    else {
      b = u; fb = fu; if (side == +1) fa *= 0.5; side = +1;
      for (int i = 0; i < NX; i++) y_out[i] = yn[i];
    }
  }
  return b;  /* the first point known at or past the crossing */
}

/* Integrate [t0, t1] from y (in/out).  Returns 0 (reached t1), 1 (event: *te, *leg, y at
   the event), -1 (step size underflow). */
static int hx_segment(hx_ctx *c, double t0, double t1, double *y, double rtol, double atol,
                      double *te, int *leg) {
  double K[NS + 1][NX], f[NX], yn[NX], fn[NX], g[3], gn[3], t = t0;
  hx_f(c, t, y, f);
  hx_g(c, t, y, g);
  double h_abs = hx_h0(c, t0, y, f, t1, rtol, atol);
  const double SAFETY = 0.9, MINF = 0.2, MAXF = 10.0, EXPO = -1.0 / 8.0;
  while (t < t1) {
    double min_step = 10 * fabs(nextafter(t, INFINITY) - t), h, tn, en;
    int rejected = 0;
    if (h_abs < min_step) h_abs = min_step;
    for (;;) {
      if (h_abs < min_step) return -1;
      tn = t + h_abs;
      if (tn > t1) tn = t1;
      h = tn - t;
      hx_step(c, t, y, f, h, K, yn, fn);
      en = hx_err(K, h, y, yn, rtol, atol);
      if (en < 1) {
        double fac = en == 0 ? MAXF : fmin(MAXF, SAFETY * pow(en, EXPO));
        if (rejected) fac = fmin(1.0, fac);
        h_abs = h * fac;
        break;
      }
      h_abs = h * fmax(MINF, SAFETY * pow(en, EXPO));
      rejected = 1;
    }
    hx_g(c, tn, yn, gn);
    double best = INFINITY, y_ev[NX], y_best[NX]; int best_leg = -1;
    for (int i = 0; i < 3; i++) {
      if (g[i] >= 0 && gn[i] <= 0) {  /* downward crossing, as solve_ivp's direction -1 */
        double u = hx_event(c, t, y, f, h, i, g[i], gn[i], K, yn, y_ev);
        if (u < best) {
          best = u; best_leg = i;
          for (int k = 0; k < NX; k++) y_best[k] = y_ev[k];
        }
      }
    }
    if (best_leg >= 0) {
      for (int i = 0; i < NX; i++) y[i] = y_best[i];
      *te = t + best; *leg = best_leg;
      return 1;
    }
    t = tn;
    for (int i = 0; i < NX; i++) { y[i] = yn[i]; f[i] = fn[i]; }
    for (int i = 0; i < 3; i++) g[i] = gn[i];
  }
  return 0;
}

/* One stance from touchdown state s0 (feet anchored there) until the first liftoff, with
   the kink of l_i at tau = half handled as hexopt.sim.simulator.Simulator.stance does.
   Returns 0 (liftoff: s1, out[0] = duration, *leg 0-2), 1 (none before tmax), 2 (failure). */
CASADI_SYMBOL_EXPORT int hx_stance(const double *s0, double sigma, const double *p,
                                   double half, double tmax, double rtol, double atol,
                                   double min_tau, double touch_tol, double *s1, double *out,
                                   int *leg, long *nfev) {
  hx_ctx c; double y[NX], td[3] = {s0[0], s0[1], s0[2]}, te = 0, F[3];
  int st;
  c.td = td; c.p = p; c.sigma = sigma; c.min_tau = min_tau; c.nfev = 0;
  for (int i = 0; i < NX; i++) y[i] = s0[i];
  st = hx_segment(&c, 0.0, half, y, rtol, atol, &te, leg);
  if (st == 0) {
    hx_g(&c, half, y, F);
    int j = 0; for (int i = 1; i < 3; i++) if (F[i] < F[j]) j = i;
    if (F[j] <= touch_tol) { te = half; *leg = j; st = 1; }  /* touching zero at the kink */
    else st = hx_segment(&c, half, tmax, y, rtol, atol, &te, leg);
  }
  *nfev = c.nfev;
  if (st == 1) { for (int i = 0; i < NX; i++) s1[i] = y[i]; out[0] = te; return 0; }
  return st == 0 ? 1 : 2;
}

/* The states at stance times ts[0..n) (ascending, in [0, the stance's end]) of the stance
   from touchdown state s0, into Y (6 per time): the same integrator without events (no
   force is watched), every step ending on a sample time and on the kink at tau = half.
   Returns 0, or 2 (step size underflow). */
CASADI_SYMBOL_EXPORT int hx_states(const double *s0, double sigma, const double *p,
                                   double half, double rtol, double atol, const double *ts,
                                   long n, double *Y, long *nfev) {
  hx_ctx c; double y[NX], td[3] = {s0[0], s0[1], s0[2]}, t = 0, te = 0;
  int leg = 0;
  c.td = td; c.p = p; c.sigma = sigma; c.min_tau = INFINITY; c.nfev = 0;
  for (int i = 0; i < NX; i++) y[i] = s0[i];
  for (long k = 0; k < n; k++) {
    if (t < half && ts[k] > half) {
      if (hx_segment(&c, t, half, y, rtol, atol, &te, &leg) != 0) { *nfev = c.nfev; return 2; }
      t = half;
    }
    if (ts[k] > t) {
      if (hx_segment(&c, t, ts[k], y, rtol, atol, &te, &leg) != 0) { *nfev = c.nfev; return 2; }
      t = ts[k];
    }
    for (int i = 0; i < NX; i++) Y[NX * k + i] = y[i];
  }
  *nfev = c.nfev;
  return 0;
}

/* `strides` strides (left then right stance) from left touchdown state s0: the touchdown
   state (S0, 6 per stance), duration (dur) and lifting leg 0-2 (legs) of every stance and
   the state after the last one (s_end), each stance exactly as hx_stance.  Returns 0, or
   hx_stance's status at the failing stance (*done: the stances completed before it). */
CASADI_SYMBOL_EXPORT int hx_run(const double *s0, long strides, const double *p,
                                double half, double tmax, double rtol, double atol,
                                double min_tau, double touch_tol, double *S0, double *dur,
                                int *legs, double *s_end, long *done, long *nfev) {
  double s[NX], out[1]; long n = 0, fe = 0; int st = 0;
  for (int i = 0; i < NX; i++) s[i] = s0[i];
  *nfev = 0;
  for (long k = 0; k < strides && st == 0; k++) {
    for (int j = 0; j < 2 && st == 0; j++, n++) {
      double *a = S0 + NX * n;
      for (int i = 0; i < NX; i++) a[i] = s[i];
      st = hx_stance(a, j == 0 ? 1.0 : -1.0, p, half, tmax, rtol, atol, min_tau, touch_tol,
                     s, out, legs + n, &fe);
      *nfev += fe;
      dur[n] = out[0];
    }
  }
  if (st != 0) n--;  /* the failing stance is not done */
  for (int i = 0; i < NX; i++) s_end[i] = s[i];
  *done = n;
  return st;
}
"""
