"""Stride animations: which gait, and what to draw at every frame (``hexopt animate``).

This module is the data side; :mod:`hexopt.plots.animation` draws.  It imports no
Matplotlib until :func:`animate` hands the frames to the drawing module.

The pipeline
------------
1. **Which gait** (:func:`load_gait`).  FILE is a ``solution.json`` written by
   ``hexopt solve`` (or the folder holding it), or a YAML problem file.  A selector
   (:class:`GaitSelector`) names the gait:

   ========================  ==========================================================
   ``straight@V``            the straight (symmetric) gait at V_des = V m/s
   ``circling@V``            the circling gait at V that turns left (heading change per
                             stride > 0); ``circling-@V`` its mirror image, turning right
   ``orbit@V``               the period-k orbit at V (``periodic_orbits`` of a solution)
   ``optimum``               the gait of the optimal design (``optimum`` section, or the
                             problem's ``design:`` objective solved now)
   ========================  ==========================================================

   V is matched to the nearest gait within :data:`SPEED_MATCH` m/s.  Without a selector:
   the optimum if there is one, else the straight gait nearest V_pref = 0.25 m/s.
   A problem file is solved here (straight gaits, optimum); circling gaits and orbits need
   the sweep of ``hexopt solve``, so for them the problem's ``results/<name>/solution.json``
   is read.  A gait that failed is refused (:class:`~hexopt.errors.SolveError`).
2. **The same trajectory the solver verified** (:func:`stride_frames`).  The simulation
   starts at the gait's fixed point (the touchdown state of its verified section state) and
   runs with the event-detecting simulator (:func:`hexopt.app.simulate.simulate_gait`);
   before anything is drawn it must come back to that state after one period to
   :data:`RETURN_TOL`.  Inside each simulated stance the state at the frame times is the
   simulator's own integration (same right-hand side, method, tolerances and the same split
   at the kink tau = pi/Omega), and every drawn force, hip position and rest length is the
   model's CasADi ``outputs`` function evaluated there: the physics has one source.
3. **What is drawn** per frame (:class:`StrideFrames`): the COM and yaw, the hips
   r + d_i e2 of the stance tripod, its feet, fixed in space during the stance by the rule of
   docs/design.md (Conventions, Feet), p_i = r(t_td) + R(theta(t_td)) b_i (legs 4-6 mirrored),
   the axial forces F_i and their inertial components, the rest lengths l_i, the stance clock
   tau and the tripod.
4. **Timing** (:class:`Timing`).  Real time is slowed by the factor ``slow``: a frame shown
   for 1/fps s of video advances the model by dt = 1 / (fps * slow) s.  Over N strides of
   total model time T (the sum of the simulated stance durations of the first N strides,
   = N x stride period for a periodic gait) there are n = floor(T / dt + 1e-9) + 1 frames
   at t_j = j dt, j = 0 .. n - 1; the video lasts n / fps s.

>>> from hexopt.app.animate import animate                              # doctest: +SKIP
>>> animate("problems/preferred.yaml", out="preferred.gif")              # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from hexopt.errors import ParameterError, ProblemError, SolveError
from hexopt.params import V_PREF, Design, Params, mirror_feet

#: Default number of strides drawn.
DEFAULT_STRIDES = 3
#: Default slow-down: one second of model time lasts this many seconds of video.
DEFAULT_SLOW = 20.0
#: Default video frame rate [frames per second].
DEFAULT_FPS = 20
#: A selector's speed matches a gait whose V_des is this close [m/s].
SPEED_MATCH = 5e-4
#: The simulation must come back to the gait's section state to this (max abs over
#: v [m/s], delta [rad], theta less the heading change [rad], omega [rad/s]).
RETURN_TOL = 1e-6
#: Formats the drawing module can write.
FORMATS = ("gif", "mp4")
#: Camera modes: "follow" keeps the body centred, "fixed" shows the whole path.
CAMERAS = ("follow", "fixed")


class GaitKind(Enum):
    """The kinds of gait a selector can name."""

    STRAIGHT = "straight"
    CIRCLING = "circling"
    ORBIT = "orbit"
    OPTIMUM = "optimum"


_SELECTOR = re.compile(r"^(straight|circling[+-]?|orbit)@([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)$"
                       r"|^(optimum)$")
SELECTOR_HELP = "straight@V, circling@V, circling-@V, orbit@V or optimum (V = V_des in m/s)"


@dataclass(frozen=True)
class GaitSelector:
    """Which gait of a solution to animate (module docstring, step 1).

    Attributes
    ----------
    kind : GaitKind
    V_des : float or None
        Desired speed [m/s]; None for the optimum.
    turn : int
        Circling gaits: +1 turns left (heading change per stride > 0), -1 right.
    """

    kind: GaitKind
    V_des: float | None = None
    turn: int = 1

    @classmethod
    def parse(cls, text: str) -> "GaitSelector":
        """Parse ``straight@0.25``, ``circling@0.35``, ``circling-@0.35``, ``orbit@0.16``,
        ``optimum``.  Raises :class:`~hexopt.errors.ParameterError` on anything else."""
        m = _SELECTOR.match(str(text).strip())
        if m is None:
            raise ParameterError("--gait", text, SELECTOR_HELP)
        if m.group(3):
            return cls(GaitKind.OPTIMUM)
        name, V = m.group(1), float(m.group(2))
        kind = GaitKind(name.rstrip("+-"))
        return cls(kind, V, -1 if name.endswith("-") else 1)

    @staticmethod
    def matches(text: str) -> bool:
        """True if ``text`` is a selector (and not, say, a file name)."""
        return _SELECTOR.match(str(text).strip()) is not None

    def __str__(self):
        if self.kind is GaitKind.OPTIMUM:
            return "optimum"
        sign = "-" if self.kind is GaitKind.CIRCLING and self.turn < 0 else ""
        return f"{self.kind.value}{sign}@{self.V_des:g}"

    @property
    def slug(self) -> str:
        """A file-name friendly form, e.g. ``circling-_0.35``."""
        return str(self).replace("@", "_")


@dataclass(frozen=True)
class AnimatedGait:
    """A verified gait to animate: where it came from and where its simulation starts.

    Attributes
    ----------
    label : str
        Short title of its panel.
    params, design : Params, Design
    touchdown_state : ndarray, shape (6,)
        State at the first left touchdown: the gait's verified section state with the COM at
        the origin.
    period_strides : int
        Strides of one period (1, or k for a period-k orbit).
    stride_period : float
        Mean stride period [s] (period / k).
    delta_theta_period : float
        Heading change over one period [rad].
    source : str
        The file it came from.
    selector : GaitSelector
    info : dict
        V_des, f_hz, spectral radius, stable, verification message, fixed point.
    """

    label: str
    params: Params
    design: Design
    touchdown_state: np.ndarray
    period_strides: int
    stride_period: float
    delta_theta_period: float
    source: str
    selector: GaitSelector
    info: dict = field(default_factory=dict)

    def identity(self) -> dict:
        """JSON-ready description for the sidecar file."""
        return {"label": self.label, "source": _shown_path(self.source),
                "selector": str(self.selector),
                "V_des_mps": self.design.V_des, "f_hz": self.design.f_hz,
                "period_strides": self.period_strides, "stride_period_s": self.stride_period,
                "feet_body_m": [list(b) for b in self.design.feet_of(self.params)],
                **self.info}


# --- which gait -------------------------------------------------------------------------

def _shown_path(path) -> str:
    """``path`` relative to the working directory when it lies inside it, else as given."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except (ValueError, OSError):
        return str(path)


def _problem_from_doc(doc: dict, where: str):
    from hexopt.app.problem import Problem
    settings = doc.get("problem_settings")
    if not isinstance(settings, dict):
        raise ProblemError(f"{where}: not a solution document of `hexopt solve` "
                           "(no problem_settings)")
    try:
        return Problem.model_validate(settings)
    except Exception as err:  # pydantic's ValidationError: say where, not how
        raise ProblemError(f"{where}: its problem_settings are not valid: {err}") from None


def _read_solution(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProblemError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ProblemError(f"{path}: cannot read it as a solution document: {err}") from None
    if not isinstance(doc, dict):
        raise ProblemError(f"{path}: not a solution document of `hexopt solve`")
    return doc


def _design_at(problem, V: float) -> Design:
    """The problem's design at V_des = V (its own speeds first, else its laws at V)."""
    from hexopt.model.laws import touchdown_feet
    for d in problem.designs():
        if abs(d.V_des - V) <= SPEED_MATCH:
            return d
    params, (law, bp) = problem.params(), problem.protocol.touchdown_law()
    return Design(float(V), float(problem.frequency_law()(V)),
                  touchdown_feet(float(V), params.feet, law, bp),
                  tuple(problem.protocol.d_shift_m), problem.protocol.l_follows_shift)


def _solver_options(problem):
    from hexopt.app.runner import solver_options
    return solver_options(problem)


def _nearest(entries, V, what, where):
    """The entry nearest V_des = V within SPEED_MATCH, else a ProblemError listing them."""
    if not entries:
        raise ProblemError(f"{where}: has no {what}")
    best = min(entries, key=lambda e: abs(e["V_des"] - V))
    if abs(best["V_des"] - V) > SPEED_MATCH:
        have = ", ".join(sorted({f"{e['V_des']:.4g}" for e in entries}, key=float))
        raise ProblemError(f"{where}: no {what} at V_des = {V:g} m/s; it has V_des = {have}")
    return best


def _refuse(entry, what, where):
    if not entry.get("success"):
        raise SolveError(f"{where}: the {what} at V_des = {entry.get('V_des', float('nan')):g} "
                         f"m/s failed ({entry.get('message', 'no message')}); there is no gait "
                         "to animate")
    ver = entry.get("verification")
    if isinstance(ver, dict) and ver.get("passed") is False:
        raise SolveError(f"{where}: the {what} at V_des = {entry['V_des']:g} m/s did not pass "
                         f"verification ({ver.get('message', '')}); refusing to animate it")


def _from_gait(gait, problem, selector, source, label) -> AnimatedGait:
    """An AnimatedGait from a solved :class:`~hexopt.analysis.gait.Gait`."""
    from hexopt.sim.simulator import section_to_state
    if not gait.success:
        raise SolveError(f"{source}: no gait at V_des = {gait.design.V_des:g} m/s, f = "
                         f"{gait.design.f_hz:g} Hz ({gait.message}); there is no gait to animate")
    ver = gait.verification
    if isinstance(ver, dict) and ver.get("passed") is False:
        raise SolveError(f"{source}: the gait at V_des = {gait.design.V_des:g} m/s did not pass "
                         f"verification ({ver.get('message', '')}); refusing to animate it")
    info = {"fixed_point": dict(zip(("v", "delta", "theta", "omega"), map(float, gait.fixed_point))),
            "spectral_radius": gait.spectral_radius, "stable": gait.stable,
            "verification": (ver or {}).get("message", "not verified")}
    return AnimatedGait(label, gait.params, gait.design, section_to_state(gait.fixed_point), 1,
                        gait.stride_period, float(gait.delta_theta), source, selector, info)


def _entry_design(entry, problem) -> Design:
    return Design(float(entry["V_des"]), float(entry["f_hz"]),
                  feet=tuple(map(tuple, entry["feet_body_m"])) if entry.get("feet_body_m") else None,
                  d_shift=tuple(problem.protocol.d_shift_m),
                  l_follows_shift=problem.protocol.l_follows_shift)


def _from_entry(entry, problem, selector, source, label) -> AnimatedGait:
    """An AnimatedGait from a gait entry of ``solution.json``."""
    from hexopt.sim.simulator import section_to_state
    fp = entry["fixed_point"]
    x = np.array([fp["v"], fp["delta"], fp["theta"], fp["omega"]], float)
    info = {"fixed_point": dict(fp), "spectral_radius": entry.get("spectral_radius"),
            "stable": entry.get("stable"),
            "verification": (entry.get("verification") or {}).get("message", "not verified")}
    return AnimatedGait(label, problem.params(), _entry_design(entry, problem), section_to_state(x),
                        1, float(entry["stride_period"]), float(entry["delta_theta_per_stride"]),
                        source, selector, info)


def _from_orbit(entry, problem, selector, source, label) -> AnimatedGait:
    """An AnimatedGait from a ``periodic_orbits`` entry (period k strides)."""
    from hexopt.sim.simulator import section_to_state
    k = int(entry["period_strides"])
    design = _design_at(problem, float(entry["V_des"]))
    if abs(design.f_hz - float(entry["f_hz"])) > 1e-9 * max(1.0, design.f_hz):
        design = Design(design.V_des, float(entry["f_hz"]), design.feet, design.d_shift,
                        design.l_follows_shift)
    x = np.asarray(entry["section_states"][0], float)
    info = {"fixed_point": dict(zip(("v", "delta", "theta", "omega"), map(float, x))),
            "spectral_radius": entry.get("spectral_radius"), "stable": entry.get("stable"),
            "verification": "passed" if (entry.get("verification") or {}).get("passed")
            else "not verified"}
    return AnimatedGait(label, problem.params(), design, section_to_state(x), k,
                        float(np.sum(entry["stance_durations"])) / k,
                        float(entry["delta_theta_per_period"]), source, selector, info)


def _select_in_doc(doc, problem, sel: GaitSelector | None, where: str) -> AnimatedGait:
    gaits = [g for g in doc.get("gaits", []) if isinstance(g, dict)]
    opt = doc.get("optimum")
    if sel is None:
        if isinstance(opt, dict) and opt.get("success"):
            sel = GaitSelector(GaitKind.OPTIMUM)
        else:
            straight = [g for g in gaits if g.get("symmetric") and g.get("success")] or \
                [g for g in gaits if g.get("symmetric")]
            if not straight:
                raise ProblemError(f"{where}: has no straight gait; choose one with --gait "
                                   f"({SELECTOR_HELP})")
            V = min(straight, key=lambda g: abs(g["V_des"] - V_PREF))["V_des"]
            sel = GaitSelector(GaitKind.STRAIGHT, float(V))
    if sel.kind is GaitKind.STRAIGHT:
        entry = _nearest([g for g in gaits if g.get("symmetric")], sel.V_des, "straight gait", where)
        _refuse(entry, "straight gait", where)
        label = f"{problem.name}: straight, V_des = {entry['V_des']:.3g} m/s"
        return _from_entry(entry, problem, sel, where, label)
    if sel.kind is GaitKind.CIRCLING:
        turning = [g for g in gaits if not g.get("symmetric") and g.get("success")
                   and np.sign(g.get("delta_theta_per_stride", 0.0)) == sel.turn]
        side = "left" if sel.turn > 0 else "right"
        entry = _nearest(turning, sel.V_des, f"verified circling gait turning {side}", where)
        _refuse(entry, "circling gait", where)
        label = f"{problem.name}: circling {side}, V_des = {entry['V_des']:.3g} m/s"
        return _from_entry(entry, problem, sel, where, label)
    if sel.kind is GaitKind.ORBIT:
        orbits = [o for o in doc.get("periodic_orbits", []) or [] if isinstance(o, dict)]
        entry = _nearest(orbits, sel.V_des, "periodic orbit", where)
        _refuse(entry, "periodic orbit", where)
        label = (f"{problem.name}: period-{entry['period_strides']} orbit, "
                 f"V_des = {entry['V_des']:.3g} m/s")
        return _from_orbit(entry, problem, sel, where, label)
    if not isinstance(opt, dict):
        raise ProblemError(f"{where}: has no optimum section (the problem optimises nothing)")
    if not opt.get("success"):
        raise SolveError(f"{where}: the optimisation failed ({opt.get('message', 'no message')});"
                         " there is no optimum to animate")
    from hexopt.analysis.gait import solve_gait
    d = opt["designs"][0]
    design = Design(float(d["V_des"]), float(d["f_hz"]), tuple(map(tuple, d["feet_body_m"])),
                    tuple(d["d_shift_m"]), bool(d["l_follows_shift"]))
    gait = solve_gait(problem.params(), design, _solver_options(problem))
    label = f"{problem.name}: optimum ({opt.get('objective')}), V_des = {design.V_des:.3g} m/s"
    return _from_gait(gait, problem, sel, where, label)


def _select_in_problem(problem, sel: GaitSelector | None, where: str) -> AnimatedGait:
    from hexopt.analysis.gait import solve_gait
    if sel is None:
        if problem.design.objective != "none":
            sel = GaitSelector(GaitKind.OPTIMUM)
        else:
            speeds = problem.speeds()
            sel = GaitSelector(GaitKind.STRAIGHT, float(speeds[np.argmin(np.abs(speeds - V_PREF))]))
    if sel.kind is GaitKind.STRAIGHT:
        design = _design_at(problem, sel.V_des)
        gait = solve_gait(problem.params(), design, _solver_options(problem))
        label = f"{problem.name}: straight, V_des = {design.V_des:.3g} m/s"
        return _from_gait(gait, problem, sel, where, label)
    if sel.kind is GaitKind.OPTIMUM:
        if problem.design.objective == "none":
            raise ProblemError(f"{where}: design.objective is none, so there is no optimum; "
                               "choose another --gait or a problem with a design objective")
        from hexopt.design.optimize import optimize_design, spec_from_problem
        res = optimize_design(problem.params(), problem.designs(), spec_from_problem(problem),
                              _solver_options(problem))
        if not res.success or not res.gaits:
            raise SolveError(f"{where}: the optimisation failed ({res.message}); there is no "
                             "optimum to animate")
        g = res.gaits[0]
        label = f"{problem.name}: optimum ({res.objective}), V_des = {g.design.V_des:.3g} m/s"
        return _from_gait(g, problem, sel, where, label)
    solved = problem.default_out_dir() / "solution.json"
    if solved.exists():
        doc = _read_solution(solved)
        return _select_in_doc(doc, _problem_from_doc(doc, str(solved)), sel, str(solved))
    raise ProblemError(f"{where}: {sel.kind.value} gaits come from the sweep of `hexopt solve`; "
                       f"run `hexopt solve {where}` first (it writes {solved}), then animate "
                       "that solution.json")


def load_gait(file, selector=None, overrides=()) -> AnimatedGait:
    """The verified gait named by ``selector`` in ``file`` (module docstring, step 1).

    Parameters
    ----------
    file : str or Path
        A ``solution.json`` (or the folder holding one) or a YAML problem file.
    selector : str, GaitSelector or None
        Which gait; None: the optimum if any, else the straight gait nearest 0.25 m/s.
    overrides : sequence of str
        ``KEY=VALUE`` overrides of a problem file (``hexopt --set``).

    Raises
    ------
    ProblemError
        A file that cannot be read, or no gait matching ``selector`` (the message lists what
        the file has).
    SolveError
        The gait failed, did not pass verification, or could not be solved.
    """
    path = Path(file)
    sel = selector if isinstance(selector, GaitSelector) or selector is None \
        else GaitSelector.parse(selector)
    if path.is_dir():
        path = path / "solution.json"
    if path.suffix.lower() == ".json":
        if overrides:
            raise ProblemError(f"{path}: --set applies to problem files, not to a solution")
        doc = _read_solution(path)
        return _select_in_doc(doc, _problem_from_doc(doc, str(path)), sel, str(path))
    from hexopt.app.problem import load_problem
    return _select_in_problem(load_problem(path, overrides), sel, str(path))


# --- timing -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Timing:
    """Frame times of an animation (module docstring, step 4).

    Attributes
    ----------
    fps : int
        Video frames per second.
    slow : float
        Slow-down factor: video seconds per model second.
    duration : float
        Model time T covered [s].
    """

    fps: int
    slow: float
    duration: float

    def __post_init__(self):
        if isinstance(self.fps, bool) or int(self.fps) != self.fps or not 1 <= self.fps <= 100:
            raise ParameterError("fps", self.fps, "a whole number from 1 to 100")
        if not (isinstance(self.slow, (int, float)) and math.isfinite(self.slow) and self.slow > 0):
            raise ParameterError("slow", self.slow, "a number > 0 (video seconds per model second)")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ParameterError("duration", self.duration, "a model time > 0 [s]")

    @property
    def dt(self) -> float:
        """Model time between frames, 1 / (fps * slow) [s]."""
        return 1.0 / (self.fps * self.slow)

    @property
    def n_frames(self) -> int:
        """floor(T / dt + 1e-9) + 1."""
        return int(math.floor(self.duration / self.dt + 1e-9)) + 1

    @property
    def times(self) -> np.ndarray:
        """Frame times t_j = j dt [s], shape (n_frames,)."""
        return np.arange(self.n_frames) * self.dt

    @property
    def video_seconds(self) -> float:
        """Length of the video, n_frames / fps [s]."""
        return self.n_frames / self.fps

    def to_dict(self) -> dict:
        return {"fps": self.fps, "slow_down": self.slow, "model_time_s": self.duration,
                "model_dt_per_frame_s": self.dt, "frames": self.n_frames,
                "video_s": self.video_seconds}


# --- frames -----------------------------------------------------------------------------

@dataclass(frozen=True)
class StrideFrames:
    """What one panel draws at each of its n frames (all SI, inertial frame).

    Attributes
    ----------
    gait : AnimatedGait
    t : ndarray, shape (n,)
        Model time [s] since the first left touchdown.
    state : ndarray, shape (n, 6)
        (x, y, theta, xdot, ydot, thetadot) [m, m, rad, m/s, m/s, rad/s].
    stance : ndarray of int, shape (n,)
        Index of the simulated stance (0 = first left stance).
    sigma : ndarray of int, shape (n,)
        Stance tripod: +1 left (legs 1-3), -1 right (legs 4-6).
    tau : ndarray, shape (n,)
        Stance clock, time since the last touchdown [s].
    legs : ndarray of int, shape (n, 3)
        Leg numbers (1-6) of the stance tripod.
    hips, feet : ndarray, shape (n, 3, 2)
        Hip r + d_i e2 and foot p_i of each stance leg [m].
    F : ndarray, shape (n, 3)
        Axial leg forces [N], > 0 in compression: F = k (l - |hip - foot|).
    force : ndarray, shape (n, 3, 2)
        Inertial components (Fx, Fy) of each leg's force on the body [N].
    l, d : ndarray, shape (n, 3)
        Rest lengths l_i and hip positions d_i along e2 [m].
    touchdown_times, durations : ndarray, shape (k,)
        Of the simulated stances [s].
    liftoff_legs : ndarray of int, shape (k,)
    perturbation_time : float or None
        Model time of the perturbed touchdown [s].
    return_error : float or None
        Max abs difference between the section state one period on and the start
        (theta less the period's heading change); None when a perturbation comes first.
    """

    gait: AnimatedGait
    t: np.ndarray
    state: np.ndarray
    stance: np.ndarray
    sigma: np.ndarray
    tau: np.ndarray
    legs: np.ndarray
    hips: np.ndarray
    feet: np.ndarray
    F: np.ndarray
    force: np.ndarray
    l: np.ndarray
    d: np.ndarray
    touchdown_times: np.ndarray
    durations: np.ndarray
    liftoff_legs: np.ndarray
    perturbation_time: float | None = None
    return_error: float | None = None

    @property
    def label(self) -> str:
        return self.gait.label

    @property
    def com(self) -> np.ndarray:
        """COM positions [m], shape (n, 2)."""
        return self.state[:, :2]


def _stance_states(sim, s0, sigma, taus):
    """States at stance times ``taus`` (sorted, >= 0) of the stance from ``s0``: the
    simulator's integration (its right-hand side, DOP853, its tolerances, the split at the
    kink tau = pi/Omega), evaluated on its dense output."""
    td = np.asarray(s0[:3], float)
    rhs = lambda tau, s: np.asarray(sim.model.rhs(s, tau, td, sigma, sim.p)).ravel()
    out = np.empty((len(taus), 6))
    # The simulator's spans: (0, pi/Omega), then (pi/Omega, its give-up time).
    pieces = [(0.0, sim.half)] + ([(sim.half, sim.tmax)] if taus.max() > sim.half else [])
    s = np.asarray(s0, float)
    for k, (lo, hi) in enumerate(pieces):
        last = k == len(pieces) - 1
        sel = (taus >= lo) & ((taus <= hi) if last else (taus < hi))
        sol = solve_ivp(rhs, (lo, hi), s, method="DOP853", rtol=sim.rtol, atol=sim.atol,
                        dense_output=True)
        if not sol.success:
            raise SolveError(f"frame integration failed: {sol.message}")
        out[sel] = sol.sol(taus[sel]).T
        s = sol.y[:, -1]
    return out


def _feet(params, design, td_state, theta, sigma):
    """Feet p_i of the stance tripod [m], shape (n, 3, 2): docs/design.md, Conventions, Feet.

    ``theta`` (n,) is used instead of theta(t_td) only for ``feet_convention: printed``."""
    b = np.asarray(design.feet_of(params), float)
    if sigma < 0:
        b = np.asarray(mirror_feet(b), float)
    th = np.full_like(theta, td_state[2]) if params.feet_convention == "physical" else theta
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    px = td_state[0] + b[None, :, 0] * c - b[None, :, 1] * s
    py = td_state[1] + b[None, :, 0] * s + b[None, :, 1] * c
    return np.stack([px, py], axis=-1)


def _return_error(res, gait) -> float:
    """Max abs difference of the section state one period (k strides) on from the start,
    theta less the period's heading change (the state reached, before any perturbation)."""
    from hexopt.sim.simulator import state_to_section
    k = gait.period_strides
    diff = state_to_section(res.liftoff_states[2 * k - 1]) - state_to_section(res.touchdown_states[0])
    diff[2] -= gait.delta_theta_period
    diff[1:3] = (diff[1:3] + math.pi) % (2 * math.pi) - math.pi
    return float(np.max(np.abs(diff)))


def stride_frames(gait: AnimatedGait, timing_or_strides=DEFAULT_STRIDES, *, fps=DEFAULT_FPS,
                  slow=DEFAULT_SLOW, perturbation=None, duration=None) -> tuple[StrideFrames, Timing]:
    """Simulate ``gait`` from its fixed point and sample what to draw at the frame times.

    Parameters
    ----------
    gait : AnimatedGait
    timing_or_strides : int
        Strides N to draw.
    fps, slow : int, float
        Frame rate and slow-down (:class:`Timing`).
    perturbation : hexopt.app.simulate.Perturbation, dict or None
        Multiply one touchdown condition (Figs. 9-10); the recovery is drawn.
    duration : float, optional
        Model time to cover [s] instead of N strides (side-by-side panels share the first
        panel's); enough strides are simulated to cover it.

    Returns
    -------
    (StrideFrames, Timing)

    Raises
    ------
    SolveError
        If the simulation fails, or does not come back to the gait's section state to
        :data:`RETURN_TOL` after one period (not the gait the solver verified).
    """
    from hexopt.app.simulate import Perturbation, simulate_gait
    strides = timing_or_strides
    if isinstance(strides, bool) or int(strides) != strides or strides < 1:
        raise ParameterError("strides", strides, "a whole number >= 1")
    strides = int(strides)
    pert = Perturbation.coerce(perturbation)
    if duration is not None:
        strides = max(1, int(math.ceil(duration / gait.stride_period - 1e-9)) + 1)
    n_sim = max(strides, gait.period_strides)  # one period at least, for the return check
    if pert is not None and pert.stride >= n_sim:
        raise ParameterError("perturbation.stride", pert.stride, f"a stride < strides = {n_sim}")
    res = simulate_gait(gait.params, gait.design, s0=gait.touchdown_state, strides=n_sim,
                        samples=2, perturbation=pert)
    if not res.success:
        raise SolveError(f"{gait.label}: the simulation from the fixed point failed "
                         f"({res.message})")
    err = None
    if pert is None or pert.stride >= gait.period_strides:
        err = _return_error(res, gait)
        if not err <= RETURN_TOL:
            raise SolveError(f"{gait.label}: the simulation from the fixed point does not come "
                             f"back to it after one period (error {err:.3g} > {RETURN_TOL:g}); "
                             "not the verified gait, refusing to animate it")
    end = res.touchdown_times + res.durations
    T = float(end[2 * strides - 1]) if duration is None else float(duration)
    timing = Timing(int(fps), float(slow), T)
    frames = _sample(res, gait, timing.times, end)
    t_pert = None if res.perturbation_index is None else float(res.t[res.perturbation_index])
    return StrideFrames(gait=gait, **frames, touchdown_times=res.touchdown_times,
                        durations=res.durations, liftoff_legs=res.liftoff_legs,
                        perturbation_time=t_pert, return_error=err), timing


def _sample(res, gait, times, end):
    """Frame arrays at ``times`` from the stances of simulation ``res``."""
    from hexopt.model.dynamics import model
    from hexopt.params import parameter_vector
    from hexopt.sim.simulator import Simulator
    sim = Simulator(gait.params, gait.design)
    mdl, p = model(gait.params), parameter_vector(gait.params, gait.design)
    joints = np.asarray(gait.params.joints, float).ravel()
    n = len(times)
    # Stance of each frame: the last touchdown at or before t (the end belongs to the last).
    k_of = np.clip(np.searchsorted(res.touchdown_times, times, side="right") - 1, 0, len(end) - 1)
    if times[-1] > end[-1] + 1e-12:
        raise SolveError("the simulation does not cover the frames")
    out = {"t": times, "state": np.empty((n, 6)), "stance": k_of, "sigma": res.sigma[k_of],
           "tau": times - res.touchdown_times[k_of], "legs": np.empty((n, 3), int),
           "hips": np.empty((n, 3, 2)), "feet": np.empty((n, 3, 2)), "F": np.empty((n, 3)),
           "force": np.empty((n, 3, 2)), "l": np.empty((n, 3)), "d": np.empty((n, 3))}
    out["tau"] = np.minimum(np.maximum(out["tau"], 0.0), res.durations[k_of])
    for k in np.unique(k_of):
        sel = np.flatnonzero(k_of == k)
        s0, sigma, taus = res.touchdown_states[k], int(res.sigma[k]), out["tau"][sel]
        S = _stance_states(sim, s0, sigma, taus)
        F, Fx, Fy, _, _, d, l = (np.asarray(v).T for v in mdl.outputs.map(len(sel))(
            S.T, taus[None, :], s0[:3], sigma, p, joints))
        th = S[:, 2]
        e2 = np.stack([-np.sin(th), np.cos(th)], axis=-1)
        out["state"][sel] = S
        out["legs"][sel] = np.arange(1, 4) + (0 if sigma > 0 else 3)
        out["hips"][sel] = S[:, None, :2] + d[:, :, None] * e2[:, None, :]
        out["feet"][sel] = _feet(gait.params, gait.design, s0, th, sigma)
        out["F"][sel], out["l"][sel], out["d"][sel] = F, l, d
        out["force"][sel] = np.stack([Fx, Fy], axis=-1)
    return out


# --- the whole thing --------------------------------------------------------------------

def sidecar_path(path) -> Path:
    """The JSON file written next to an animation: ``<name>.json``."""
    path = Path(path)
    return path.with_suffix(".json")


def animate(file, gait=None, *, out=None, strides=DEFAULT_STRIDES, slow=DEFAULT_SLOW,
            fps=DEFAULT_FPS, camera="follow", compare=None, perturb=None, fmt=None,
            overrides=(), dpi=72, title=None, labels=None) -> dict:
    """Render an animation of one gait, or of two side by side, and write its sidecar JSON.

    Parameters
    ----------
    file : str or Path
        ``solution.json`` (or its folder) or a YAML problem file.
    gait : str, GaitSelector or None
        Selector of the gait in ``file`` (:func:`load_gait`).
    out : str or Path, optional
        The animation file; default ``results/<problem>/animate/<selector>.gif`` next to the
        problem's results (``<solution folder>/animate/...`` for a solution).
    strides : int
        Strides N of the (first) gait to draw.
    slow : float
        Slow-down factor (video seconds per model second).
    fps : int
        Video frame rate.
    camera : {"follow", "fixed"}
    compare : str, tuple or None
        A second gait drawn beside the first over the same model time: a selector in the
        same file, a file (its default gait), ``(file, selector)`` or ``"FILE:SELECTOR"``.
    perturb : Perturbation, dict or None
        Perturb every panel at the same touchdown (Figs. 9-10).
    fmt : {"gif", "mp4"}, optional
        Default: from the suffix of ``out``, else gif.  MP4 needs ffmpeg.
    overrides : sequence of str
        ``--set`` overrides of a problem file (applied to ``compare``'s file too if it is the
        same file).
    dpi : int
        Resolution of the frames.
    title : str, optional
        Figure title.
    labels : sequence of str, optional
        Panel titles instead of the gaits' own labels.

    Returns
    -------
    dict
        The sidecar document: ``path``, ``sidecar``, ``bytes``, timing, gaits, render time.
    """
    from hexopt.plots.animation import mp4_available, render_animation
    from hexopt.results.io import write_json_atomic
    t_start = time.perf_counter()
    if camera not in CAMERAS:
        raise ParameterError("camera", camera, f"one of {CAMERAS}")
    if out is not None and fmt is None:
        suffix = Path(out).suffix.lower().lstrip(".")
        fmt = suffix if suffix in FORMATS else "gif"
    fmt = fmt or "gif"
    if fmt not in FORMATS:
        raise ParameterError("format", fmt, f"one of {FORMATS}")
    if fmt == "mp4" and not mp4_available():
        raise ParameterError("format", "mp4", "gif: MP4 needs ffmpeg, which Matplotlib cannot find "
                             "on this machine")
    first = load_gait(file, gait, overrides)
    panels = [first]
    if compare is not None:
        f2, s2 = _compare_target(compare, file)
        panels.append(load_gait(f2, s2, overrides if Path(f2) == Path(file) else ()))
    if labels is not None:
        if len(labels) != len(panels):
            raise ParameterError("labels", labels, f"{len(panels)} panel title(s)")
        panels = [replace(g, label=str(lab)) for g, lab in zip(panels, labels)]
    t_solved = time.perf_counter()
    frames0, timing = stride_frames(panels[0], strides, fps=fps, slow=slow, perturbation=perturb)
    frames = [frames0] + [stride_frames(g, strides, fps=fps, slow=slow, perturbation=perturb,
                                        duration=timing.duration)[0] for g in panels[1:]]
    t_framed = time.perf_counter()
    if out is None:
        out = _default_path(file, panels, fmt)
    out = Path(out)
    if out.suffix.lower() != f".{fmt}":
        out = out.with_name(out.name + f".{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = render_animation(frames, timing, out, camera=camera, fmt=fmt, dpi=dpi, title=title)
    t_end = time.perf_counter()
    doc = {"path": _shown_path(out), "format": fmt, "bytes": out.stat().st_size, **timing.to_dict(),
           "strides": int(strides), "camera": camera,
           "perturbation": None if perturb is None else _plain_perturbation(perturb),
           "gaits": [dict(g.identity(), return_error=f.return_error,
                          perturbation_time_s=f.perturbation_time) for g, f in zip(panels, frames)],
           "force_scale_m_per_N": meta.get("force_scale_m_per_N"),
           "time_s": {"gaits": t_solved - t_start, "frames": t_framed - t_solved,
                      "render": t_end - t_framed, "total": t_end - t_start}}
    side = sidecar_path(out)
    doc["sidecar"] = _shown_path(side)
    write_json_atomic(side, doc)
    return doc


def _plain_perturbation(perturb):
    from hexopt.app.simulate import Perturbation
    p = Perturbation.coerce(perturb)
    return {"stride": p.stride, "variable": p.variable, "factor": p.factor}


def _compare_target(compare, file):
    """(file, selector) of the ``compare`` argument of :func:`animate`."""
    if isinstance(compare, (tuple, list)):
        f2, s2 = compare
        return Path(f2), s2
    text = str(compare)
    if GaitSelector.matches(text):
        return Path(file), text
    head, sep, tail = text.rpartition(":")
    if sep and GaitSelector.matches(tail) and head:
        return Path(head), tail
    return Path(text), None


def _default_path(file, panels, fmt) -> Path:
    path = Path(file)
    if path.is_dir():
        root = path
    elif path.suffix.lower() == ".json":
        root = path.parent
    else:
        from hexopt.app.problem import load_problem
        root = load_problem(path).default_out_dir()
    name = "_vs_".join(g.selector.slug for g in panels)
    return root / "animate" / f"{name}.{fmt}"
