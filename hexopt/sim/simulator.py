"""Event-detecting hybrid simulation with scipy, independent of the transcription.

It integrates the CasADi right-hand side of :mod:`hexopt.model.dynamics` with an adaptive
``solve_ivp`` scheme and finds liftoff as the first downward zero crossing, after
touchdown, of any force of the stance tripod (docs/design.md, Conventions).  The kink of l_i at
tau = pi/Omega is handled by stopping and restarting the integration there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexopt.model.dynamics import model as standard_model
from hexopt.params import Design, Params

#: Tolerances of the verification integrator.
RTOL, ATOL = 1e-12, 1e-14


@dataclass
class Stance:
    """One simulated stance.

    Attributes
    ----------
    sigma : int
        +1 left tripod (legs 1-3), -1 right tripod (legs 4-6).
    t0 : float
        Touchdown time [s].
    duration : float
        Stance duration [s].
    liftoff_leg : int
        Leg whose force reached zero first, numbered 1-6 as in the paper.
    s0, s1 : ndarray, shape (6,)
        State at touchdown and at liftoff.
    t, s : ndarray
        Sample times [s], shape (n,), and states, shape (n, 6), if recorded.
    """

    sigma: int
    t0: float
    duration: float
    liftoff_leg: int
    s0: np.ndarray
    s1: np.ndarray
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    s: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


class Simulator:
    """Hybrid simulator for one model and design.

    Parameters
    ----------
    params : Params
    design : Design
    rtol, atol : float
        ``solve_ivp`` tolerances.
    max_stance : float
        Give up on a stance that has not lifted off after this many half periods.
    model : Model, optional
        The model to simulate (default ``model(params)``, the paper's); its layout packs
        ``p`` from ``params`` and ``design`` (``Params.values`` fill added parameters).
    """

    def __init__(self, params: Params, design: Design, rtol=RTOL, atol=ATOL, max_stance=2.0,
                 model=None):
        self.params, self.design = params, design
        self.model = model if model is not None else standard_model(params)
        self.p = self.model.layout.pack(params, design)
        self.rtol, self.atol = rtol, atol
        self.half = math.pi / design.omega
        self.tmax = max_stance * self.half
        # A force this small at pi/Omega counts as touching zero [N].
        self.touch_tol = 1e-8 * float(np.max(np.abs(params.amplitudes)))
        self._rhs = self.model.rhs
        self._forces = self.model.forces

    def stance(self, s0, sigma, t0=0.0, samples=0, min_tau=1e-9):
        """Integrate one stance from touchdown state ``s0`` until the first liftoff.

        Parameters
        ----------
        s0 : array_like, shape (6,)
        sigma : {+1, -1}
        t0 : float
            Touchdown time [s] (only shifts the recorded time axis).
        samples : int
            If > 0, record this many states evenly spaced over the stance.
        min_tau : float
            Crossings before this stance time [s] are the touchdown zero and are ignored.
        """
        s0 = np.asarray(s0, float)
        td = s0[:3].copy()
        rhs = lambda tau, s: np.asarray(self._rhs(s, tau, td, sigma, self.p)).ravel()

        def make_event(i):
            def ev(tau, s):
                if tau < min_tau:
                    return 1.0
                return float(self._forces(s, tau, td, sigma, self.p)[i])
            ev.terminal, ev.direction = True, -1
            return ev

        events = [make_event(i) for i in range(3)]
        # Integrate up to the kink at pi/Omega, then beyond it if no leg has lifted off.
        tau0, s, dense = 0.0, s0, []
        from scipy.integrate import solve_ivp  # lazily: scipy.integrate imports scipy.optimize
        for tau1 in (self.half, self.tmax):
            sol = solve_ivp(rhs, (tau0, tau1), s, method="DOP853", rtol=self.rtol,
                            atol=self.atol, events=events, dense_output=samples > 0)
            dense.append((tau0, sol))
            hit = [(te[0], i) for i, te in enumerate(sol.t_events) if len(te)]
            if hit:
                tau_lo, leg = min(hit)
                s1 = sol.y_events[leg][0]
                break
            tau0, s = tau1, sol.y[:, -1]
            # At pi/Omega every design force touches zero without crossing it (eq. 11 has
            # |sin|); on (or within ``touch_tol`` of) the design path that touch is the liftoff.
            f_kink = np.asarray(self._forces(s, tau0, td, sigma, self.p)).ravel()
            if tau1 == self.half and f_kink.min() <= self.touch_tol:
                tau_lo, leg, s1 = tau0, int(np.argmin(f_kink)), s
                break
        else:
            raise RuntimeError(f"no liftoff within {self.tmax:.4g} s of touchdown")
        stance = Stance(sigma, t0, tau_lo, leg + 1 + (0 if sigma > 0 else 3), s0, s1)
        if samples:
            ts = np.linspace(0.0, tau_lo, samples)
            ys = np.empty((samples, 6))
            for lo, sol in dense:
                sel = ts >= lo
                ys[sel] = sol.sol(ts[sel]).T
            stance.t, stance.s = t0 + ts, ys
        return stance

    def run(self, s0, strides=1, samples=0, perturb=None):
        """Simulate ``strides`` full strides (left then right stance) from left touchdown.

        Parameters
        ----------
        s0 : array_like, shape (6,)
        strides : int
        samples : int
            States recorded per stance (0: none).
        perturb : callable or None
            ``perturb(k, s) -> s`` applied to the touchdown state of stride ``k`` (0-based)
            before it is integrated; used for the experiments of Figs. 9-10.
        """
        out, s, t = [], np.asarray(s0, float), 0.0
        for k in range(strides):
            if perturb is not None:
                s = np.asarray(perturb(k, s.copy()), float)
            for sigma in (1, -1):
                st = self.stance(s, sigma, t, samples)
                out.append(st)
                s, t = st.s1, t + st.duration
        return out


# --- Poincare-section coordinates --------------------------------------------------------

def state_to_section(s):
    """Touchdown state (6,) -> section coordinates x = (v, delta, theta, omega).

    v = |rdot| [m/s]; delta [rad] is the angle of the COM velocity from the body axis e2
    (counter-clockwise positive); theta [rad] yaw; omega [rad/s] yaw rate.
    """
    v = math.hypot(s[3], s[4])
    heading = math.atan2(-s[3], s[4])  # angle of rdot from the inertial y axis
    delta = (heading - s[2] + math.pi) % (2 * math.pi) - math.pi
    return np.array([v, delta, s[2], s[5]])


def section_to_state(x):
    """Section coordinates (v, delta, theta, omega) -> touchdown state with r = 0."""
    v, delta, theta, omega = x
    a = theta + delta
    return np.array([0.0, 0.0, theta, -v * math.sin(a), v * math.cos(a), omega])


def design_touchdown_state(params: Params, design: Design, model=None):
    """State at left touchdown on the design path (theta = omega = 0).

    ``model`` (default ``model(params)``) gives the design path and the layout of ``p``.
    """
    mdl = model if model is not None else standard_model(params)
    out = mdl.design(0.0, mdl.layout.pack(params, design))
    return np.array([0.0, 0.0, 0.0, float(out[2]), float(out[3]), 0.0])
