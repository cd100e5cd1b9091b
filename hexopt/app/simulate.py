"""Forward simulation of the hybrid model over many strides (``hexopt simulate``).

:func:`simulate_gait` runs the event-detecting simulator of :mod:`hexopt.sim.simulator` and
evaluates every output (leg forces, moments, inputs) with the CasADi ``outputs`` function of
the model on the simulator's samples, so the physics has one source.  :func:`run_simulate`
is the library side of the command line.  The paper's Figs. 5, 6, 7, 9 and 10 are drawn by
:mod:`hexopt.paper.simulation_figures`.

>>> from hexopt import Params, Design
>>> res = simulate_gait(Params(), Design(V_des=0.25, f_hz=10.0), strides=2)  # doctest: +SKIP
>>> res.liftoff_legs                                                         # doctest: +SKIP
array([3, 5, 3, 6])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexopt.analysis.gait import solve_gait
from hexopt.errors import ParameterError
from hexopt.params import LAYOUT, Design, Params
from hexopt.sim.simulator import Simulator, design_touchdown_state, state_to_section

#: Touchdown conditions that a perturbation may multiply, and their index in the state.
PERTURBABLE = {"theta": 2, "xdot": 3, "ydot": 4, "thetadot": 5}
STATE_NAMES = ("x", "y", "theta", "xdot", "ydot", "thetadot")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
#: Per-leg output series of :class:`SimulationResult` (name, unit); each is (n, 6).
LEG_SERIES = (("F", "N"), ("Fx", "N"), ("Fy", "N"), ("M_com", "N m"), ("M_joint", "N m"),
              ("d", "m"), ("l", "m"))


@dataclass(frozen=True)
class Perturbation:
    """Multiply one touchdown condition at the start of a stride (Figs. 9-10).

    Attributes
    ----------
    stride : int
        Stride (0-based) at whose left touchdown the state is changed.
    variable : {"theta", "xdot", "ydot", "thetadot"}
        The touchdown condition multiplied.
    factor : float
        The factor; the paper doubles (2.0).
    """

    stride: int
    variable: str
    factor: float = 2.0

    def __post_init__(self):
        if isinstance(self.stride, bool) or int(self.stride) != self.stride or self.stride < 0:
            raise ParameterError("perturbation.stride", self.stride, "a whole number >= 0")
        if self.variable not in PERTURBABLE:
            raise ParameterError("perturbation.variable", self.variable,
                                 f"one of {tuple(PERTURBABLE)}")
        if not math.isfinite(self.factor):
            raise ParameterError("perturbation.factor", self.factor, "a finite number")
        object.__setattr__(self, "stride", int(self.stride))
        object.__setattr__(self, "factor", float(self.factor))

    @classmethod
    def coerce(cls, obj) -> "Perturbation | None":
        """A Perturbation from None, a Perturbation, a dict or any object with the fields."""
        if obj is None or isinstance(obj, cls):
            return obj
        get = obj.get if isinstance(obj, dict) else lambda k, d=None: getattr(obj, k, d)
        return cls(get("stride"), get("variable"), get("factor", 2.0))

    def apply(self, s):
        """The perturbed copy of touchdown state ``s`` (6,)."""
        s = np.array(s, float)
        s[PERTURBABLE[self.variable]] *= self.factor
        return s


@dataclass
class SimulationResult:
    """Time series of a multi-stride simulation.  ``success`` False: it stopped early.

    Samples are taken per stance, both ends included, so the time of every touchdown appears
    twice (end of one stance, start of the next): the leg forces jump there.

    Attributes
    ----------
    params, design : Params, Design
    t : ndarray, shape (n,)
        Time [s] since the initial touchdown.
    state : ndarray, shape (n, 6)
        (x [m], y [m], theta [rad], xdot [m/s], ydot [m/s], thetadot [rad/s]).
    stance : ndarray of int, shape (n,)
        Index of the stance each sample belongs to (0 = first left stance).
    tau : ndarray, shape (n,)
        Stance clock, time since the last touchdown [s].
    F, Fx, Fy : ndarray, shape (n, 6)
        Axial force (> 0 in compression) and its inertial components [N] of legs 1-6
        (column i-1 is leg i); NaN for legs in swing.
    M_com, M_joint : ndarray, shape (n, 6)
        Moment of each leg force about the COM and about its coxa-femur joint [N m].
    d, l : ndarray, shape (n, 6)
        Hip positions along e2 and unstressed leg lengths [m] of the stance legs.
    M : ndarray, shape (n,)
        Total moment about the COM [N m].
    V_e1, V_e2 : ndarray, shape (n,)
        COM velocity in the body frame: along e1 (to the right) and e2 (forward) [m/s].
    sigma : ndarray of int, shape (k,)
        Tripod of each of the k stances (+1 left, -1 right).
    touchdown_times, durations : ndarray, shape (k,)
        Touchdown instant and duration of each stance [s].
    liftoff_legs : ndarray of int, shape (k,)
        Leg (1-6) whose force reached zero first in each stance.
    touchdown_states, liftoff_states : ndarray, shape (k, 6)
        State at each touchdown (after any perturbation) and at each liftoff.
    perturbation : Perturbation or None
    perturbation_index : int or None
        Sample index of the perturbed touchdown.
    """

    params: Params
    design: Design
    success: bool = True
    message: str = "simulated"
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    stance: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    tau: np.ndarray = field(default_factory=lambda: np.zeros(0))
    F: np.ndarray = None
    Fx: np.ndarray = None
    Fy: np.ndarray = None
    M_com: np.ndarray = None
    M_joint: np.ndarray = None
    d: np.ndarray = None
    l: np.ndarray = None
    M: np.ndarray = None
    V_e1: np.ndarray = None
    V_e2: np.ndarray = None
    sigma: np.ndarray = None
    touchdown_times: np.ndarray = None
    durations: np.ndarray = None
    liftoff_legs: np.ndarray = None
    touchdown_states: np.ndarray = None
    liftoff_states: np.ndarray = None
    perturbation: Perturbation | None = None
    perturbation_index: int | None = None

    @property
    def strides(self) -> int:
        """Number of complete strides (left and right stance)."""
        return len(self.durations) // 2

    def section_states(self) -> np.ndarray:
        """Section coordinates (v, delta, theta, omega) at every left touchdown, (k, 4),
        including the state reached after the last complete stride."""
        left = [s for s, sg in zip(self.touchdown_states, self.sigma) if sg > 0]
        if self.strides:
            left.append(self.liftoff_states[2 * self.strides - 1])
        return np.array([state_to_section(s) for s in left])

    def mean_speed(self, first_stride=0) -> float:
        """Distance over time [m/s] between the left touchdown of ``first_stride`` and the
        end of the last complete stride."""
        if self.strides <= first_stride:
            return float("nan")
        a = self.touchdown_states[2 * first_stride]
        b = self.liftoff_states[2 * self.strides - 1]
        dt = self.touchdown_times[2 * self.strides - 1] + self.durations[2 * self.strides - 1] \
            - self.touchdown_times[2 * first_stride]
        return math.hypot(b[0] - a[0], b[1] - a[1]) / dt

    def summary(self, n=4) -> dict:
        """Liftoff legs and durations of the first ``n`` stances and the final state."""
        sec = self.section_states()
        out = {"success": self.success, "message": self.message, "strides": self.strides,
               "first_stances": [{"tripod": "left" if sg > 0 else "right",
                                  "liftoff_leg": int(leg), "duration_s": float(T)}
                                 for sg, leg, T in zip(self.sigma[:n], self.liftoff_legs[:n],
                                                       self.durations[:n])],
               "mean_speed_mps": self.mean_speed(),
               "perturbation": None if self.perturbation is None else vars(self.perturbation)}
        if len(sec):
            out["final_section_state"] = dict(zip(("v", "delta", "theta", "omega"),
                                                  map(float, sec[-1])))
            out["final_state"] = dict(zip(STATE_NAMES, map(float, self.liftoff_states[-1])))
        return out

    def plot(self, **kw):
        """Overview figure (:func:`hexopt.plots.simulation.plot_trajectory`)."""
        from hexopt.plots.simulation import plot_trajectory
        return plot_trajectory(self, **kw)


# --- simulation ---------------------------------------------------------------------------

def simulate_gait(params: Params, design: Design, s0=None, strides=10, samples=200,
                  perturbation=None, settle_strides=0, model=None) -> SimulationResult:
    """Simulate ``strides`` full strides and evaluate the leg outputs on the samples.

    Parameters
    ----------
    params : Params
    design : Design
    s0 : array_like, shape (6,), optional
        State at the first left touchdown.  Default: the design touchdown state of
        eq. (9) (theta = omega = 0).
    strides : int
        Full strides (left + right stance) to simulate, >= 1.
    samples : int
        Samples per stance, >= 2 (both ends included).
    perturbation : Perturbation, dict or None
        ``{stride, variable, factor}``: multiply that touchdown condition at the left
        touchdown of stride ``stride`` (0-based) and keep integrating (Figs. 9-10).
    settle_strides : int
        Strides simulated (and discarded) from ``s0`` before recording; the recording then
        starts at the state reached, translated to the origin (translation invariance).
    model : Model, optional
        The model to simulate (default the paper's, ``model(params)``); its added
        parameters come from ``params.values`` (e.g. an actuation optimum's coefficients).

    Returns
    -------
    SimulationResult
        With ``success`` False and the stances up to the failure when a stance does not
        lift off within two half periods.
    """
    if isinstance(strides, bool) or int(strides) != strides or strides < 1:
        raise ParameterError("strides", strides, "a whole number >= 1")
    if isinstance(samples, bool) or int(samples) != samples or samples < 2:
        raise ParameterError("samples", samples, "a whole number >= 2")
    if isinstance(settle_strides, bool) or int(settle_strides) != settle_strides \
            or settle_strides < 0:
        raise ParameterError("settle_strides", settle_strides, "a whole number >= 0")
    pert = Perturbation.coerce(perturbation)
    if pert is not None and pert.stride >= strides:
        raise ParameterError("perturbation.stride", pert.stride, f"a stride < strides = {strides}")
    sim = Simulator(params, design, model=model)
    s = design_touchdown_state(params, design) if s0 is None else np.array(s0, float)
    if s.shape != (6,) or not np.all(np.isfinite(s)):
        raise ParameterError("s0", s0, "6 finite numbers (x, y, theta, xdot, ydot, thetadot)")
    res = SimulationResult(params, design, perturbation=pert)
    if settle_strides:
        try:
            s = sim.run(s, int(settle_strides))[-1].s1.copy()
        except RuntimeError as exc:
            res.success, res.message = False, f"settling failed: {exc}"
            return _collect(res, sim, [])
        s[:2] = 0.0
    stances = []
    # Simulator.run raises on a stance with no liftoff; go stride by stride to keep the rest.
    try:
        for k in range(int(strides)):
            if pert is not None and k == pert.stride:
                s = pert.apply(s)
            t0 = stances[-1].t0 + stances[-1].duration if stances else 0.0
            for sigma in (1, -1):
                st = sim.stance(s, sigma, t0, int(samples))
                stances.append(st)
                s, t0 = st.s1, t0 + st.duration
    except RuntimeError as exc:
        res.success, res.message = False, f"stance {len(stances)}: {exc}"
    return _collect(res, sim, stances)


def _collect(res: SimulationResult, sim: Simulator, stances) -> SimulationResult:
    """Fill ``res`` from the simulator's stances, evaluating the CasADi outputs."""
    mdl, p = sim.model, sim.p  # the joints of the moments are p's (params.joints)
    n_all = sum(len(st.t) for st in stances)
    series = {name: np.full((n_all, 6), np.nan) for name, _ in LEG_SERIES}
    t, S, idx, tau = [], [], [], []
    row, maps = 0, {}
    for k, st in enumerate(stances):
        n = len(st.t)
        if n not in maps:
            maps[n] = mdl.outputs.map(n)
        taus = st.t - st.t0
        outs = maps[n](st.s.T, taus[None, :], st.s0[:3], st.sigma, p)
        cols = slice(0, 3) if st.sigma > 0 else slice(3, 6)
        for (name, _), val in zip(LEG_SERIES, outs):
            series[name][row:row + n, cols] = np.asarray(val).T
        t.append(st.t), S.append(st.s), idx.append(np.full(n, k)), tau.append(taus)
        row += n
    cat = lambda a, shape: np.concatenate(a) if a else np.zeros(shape)
    res.t, res.state = cat(t, 0), cat(S, (0, 6))
    res.stance, res.tau = cat(idx, 0).astype(int), cat(tau, 0)
    for name, val in series.items():
        setattr(res, name, val)
    res.M = np.nansum(res.M_com, axis=1)
    th, vx, vy = res.state[:, 2], res.state[:, 3], res.state[:, 4]
    res.V_e1 = vx * np.cos(th) + vy * np.sin(th)
    res.V_e2 = -vx * np.sin(th) + vy * np.cos(th)
    res.sigma = np.array([st.sigma for st in stances], int)
    res.touchdown_times = np.array([st.t0 for st in stances])
    res.durations = np.array([st.duration for st in stances])
    res.liftoff_legs = np.array([st.liftoff_leg for st in stances], int)
    res.touchdown_states = np.array([st.s0 for st in stances]).reshape(-1, 6)
    res.liftoff_states = np.array([st.s1 for st in stances]).reshape(-1, 6)
    if res.perturbation is not None and 2 * res.perturbation.stride < len(stances):
        res.perturbation_index = int(np.flatnonzero(res.stance == 2 * res.perturbation.stride)[0])
    return res


# --- files ---------------------------------------------------------------------------------

def trajectory_columns() -> list[tuple[str, str]]:
    """(name, unit) of the trajectory table, in the order of the CSV columns."""
    cols = [("t", "s"), ("stance", "-"), ("tau", "s")]
    cols += list(zip(STATE_NAMES, STATE_UNITS))
    cols += [("V_e1", "m/s"), ("V_e2", "m/s"), ("M", "N m")]
    cols += [(f"{name}{i}", unit) for name, unit in LEG_SERIES for i in range(1, 7)]
    return cols


def trajectory_table(result: SimulationResult) -> np.ndarray:
    """The trajectory as an (n, len(trajectory_columns())) array."""
    parts = [result.t[:, None], result.stance[:, None], result.tau[:, None], result.state,
             result.V_e1[:, None], result.V_e2[:, None], result.M[:, None]]
    parts += [getattr(result, name) for name, _ in LEG_SERIES]
    return np.hstack(parts)


def save_trajectory(result: SimulationResult, path) -> tuple[Path, Path]:
    """Write ``result`` to ``<path>.npz`` and ``<path>.csv`` (any suffix of path is dropped).

    The NPZ holds every array of the result under its attribute name plus ``p`` (the model
    parameter vector), ``p_names`` (the name of each entry of ``p``, ``LAYOUT.names``) and
    ``columns``; the CSV holds one row per sample with a header row
    ``name [unit]`` (legs in swing are empty cells).

    Returns
    -------
    (npz_path, csv_path)
    """
    base = Path(path)
    base = base.with_suffix("") if base.suffix in (".npz", ".csv") else base
    base.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: getattr(result, name) for name in
              ("t", "state", "stance", "tau", "M", "V_e1", "V_e2", "sigma", "touchdown_times",
               "durations", "liftoff_legs", "touchdown_states", "liftoff_states")}
    arrays.update({name: getattr(result, name) for name, _ in LEG_SERIES})
    cols = trajectory_columns()
    npz = base.with_name(base.name + ".npz")
    np.savez_compressed(npz, **arrays, p=LAYOUT.pack(result.params, result.design),
                        p_names=np.array(LAYOUT.names),
                        columns=np.array([f"{n} [{u}]" for n, u in cols]),
                        V_des=result.design.V_des, f_hz=result.design.f_hz,
                        m=result.params.m, I=result.params.I, k=result.params.k)
    csv = base.with_name(base.name + ".csv")
    table = trajectory_table(result)
    with open(csv, "w", encoding="utf-8") as fh:
        fh.write(",".join(f"{n} [{u}]" for n, u in cols) + "\n")
        for row in table:
            fh.write(",".join("" if np.isnan(v) else repr(float(v)) for v in row) + "\n")
    return npz, csv


# --- command line ----------------------------------------------------------------------------

def simulated_design(problem, speed=None):
    """The design ``hexopt simulate`` simulates: the problem's only speed, or ``speed``.

    Parameters
    ----------
    problem : hexopt.app.problem.Problem
    speed : float, optional
        V_des [m/s]; must be one of the problem's speeds.  Required when it has several.

    Raises
    ------
    ProblemError
        Several speeds and no ``speed``, or a ``speed`` the problem does not have; the
        message lists the speeds.
    """
    from hexopt.errors import ProblemError
    designs = problem.designs()
    listed = ", ".join(f"{d.V_des:g}" for d in designs)
    if speed is None:
        if len(designs) == 1:
            return designs[0]
        raise ProblemError(f"{problem.name} has {len(designs)} speeds ({listed} m/s); "
                           f"choose the one to simulate with --speed V")
    match = [d for d in designs if abs(d.V_des - float(speed)) <= 1e-9 * max(1.0, abs(speed))]
    if not match:
        raise ProblemError(f"--speed {speed:g}: not a speed of {problem.name} ({listed} m/s); "
                           f"add it with --set protocol.speeds=[{speed:g}]")
    return match[0]


def run_simulate(problem, out_dir, *, strides=None, progress=True, samples=200,
                 speed=None) -> dict:
    """Library side of ``hexopt simulate``: simulate the problem's design at one speed
    (:func:`simulated_design`: its only speed, or ``speed``).

    The simulation starts at the fixed point of the periodic gait (``solve_gait`` with the
    problem's solver settings); if no gait is found it starts at the design touchdown
    state and says so.  Writes ``trajectory.npz``, ``trajectory.csv``, ``simulation.json``
    and (if ``problem.output.figures``) ``trajectory.png`` and, with a perturbation,
    ``perturbation.png`` into ``out_dir``.

    Parameters
    ----------
    problem : hexopt.app.problem.Problem
    out_dir : path
    strides : int, optional
        Overrides ``problem.simulate.strides``.
    progress : bool
        Show a progress bar on stderr.
    samples : int
        Samples per stance.
    speed : float, optional
        V_des [m/s] to simulate, one of the problem's speeds (required with several).

    Returns
    -------
    dict
        Summary: ``V_des`` [m/s], ``f_hz`` [Hz], ``gait_found`` (whether the start is the
        periodic gait's fixed point), ``start`` (what the simulation starts from, for
        people), liftoff legs and durations of the first stances, final section state,
        ``files`` written.
    """
    from hexopt.results.io import write_json_atomic
    from hexopt.app.progress import progress as bar

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from hexopt.app.runner import solver_options
    params, design = problem.params(), simulated_design(problem, speed)
    n = int(strides if strides is not None else problem.simulate.strides)
    pert = Perturbation.coerce(problem.simulate.perturbation)
    opts = solver_options(problem)
    with bar(total=n + 1, desc="simulate", enabled=progress) as pb:
        gait = solve_gait(params, design, opts)
        pb.update(1)
        if gait.success:
            s0, start = gait.touchdown_state(), "fixed point of the periodic gait"
        else:
            s0 = design_touchdown_state(params, design)
            start = f"design touchdown state (no periodic gait: {gait.message})"
        res = simulate_gait(params, design, s0=s0, strides=n, samples=samples, perturbation=pert)
        pb.update(n)
    npz, csv = save_trajectory(res, out / "trajectory")
    files = [npz.name, csv.name]
    if problem.output.figures:
        from hexopt.plots.simulation import plot_perturbation, plot_trajectory, save_figure
        files.append(save_figure(plot_trajectory(res), out / "trajectory.png").name)
        if pert is not None:
            files.append(save_figure(plot_perturbation(res), out / "perturbation.png").name)
    summary = {"V_des": design.V_des, "f_hz": design.f_hz, "gait_found": gait.success,
               "start": start,
               "initial_state": dict(zip(STATE_NAMES, map(float, s0))),
               "fixed_point": dict(zip(("v", "delta", "theta", "omega"),
                                       map(float, gait.fixed_point))) if gait.success else None,
               **res.summary(), "files": files + ["simulation.json"]}
    write_json_atomic(out / "simulation.json", summary)
    return summary
