"""Which gait to animate: selectors, and the verified gait they name in a file.

A FILE is a ``solution.json`` written by ``hexopt solve`` (or the folder holding it), or a
YAML problem file.  A selector (:class:`GaitSelector`) names the gait:

========================  ==============================================================
``straight@V``            the straight (symmetric) gait at V_des = V m/s
``circling@V``            the circling gait at V that turns left (heading change per
                          stride > 0); ``circling-@V`` its mirror image, turning right
``orbit@V``               the period-k orbit at V (``periodic_orbits`` of a solution)
``optimum``               the gait of the optimal design (``optimum`` section, or the
                          problem's ``design:`` objective solved now)
========================  ==============================================================

V is matched to the nearest gait within :data:`SPEED_MATCH` m/s.  Without a selector: the
optimum if there is one, else the straight gait nearest V_pref = 0.25 m/s.  A problem file
is solved here (straight gaits, optimum); circling gaits and orbits need the sweep of
``hexopt solve``, so for them the problem's ``results/<name>/solution.json`` is read.  A gait
that failed, or did not pass verification, is refused (:class:`~hexopt.errors.SolveError`).
:func:`load_gait` returns an :class:`AnimatedGait`: the design and the touchdown state of the
gait's verified section state, where :mod:`hexopt.app.animate` starts its simulation.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from hexopt.errors import ParameterError, ProblemError, SolveError
from hexopt.params import V_PREF, Design, Params

#: A selector's speed matches a gait whose V_des is this close [m/s].
SPEED_MATCH = 5e-4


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
    model : Model or None
        The model the gait belongs to (an actuation optimum's, whose spline coefficients
        are in ``params.values``); None: the paper's.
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
    model: object = None

    def identity(self) -> dict:
        """JSON-ready description for the sidecar file."""
        return {"label": self.label, "source": shown_path(self.source),
                "selector": str(self.selector),
                "V_des_mps": self.design.V_des, "f_hz": self.design.f_hz,
                "period_strides": self.period_strides, "stride_period_s": self.stride_period,
                "feet_body_m": [list(b) for b in self.design.feet_of(self.params)],
                **self.info}


# --- which gait -------------------------------------------------------------------------

def shown_path(path) -> str:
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


def gait_panel(gait, source: str = "python") -> AnimatedGait:
    """An AnimatedGait from a solved straight or circling :class:`~hexopt.analysis.gait.Gait`
    (of the paper's model), labelled by its kind and speed; refused like any other if it
    failed or did not verify."""
    straight = bool(gait.symmetric)
    turn = 1 if straight or gait.delta_theta > 0 else -1
    sel = GaitSelector(GaitKind.STRAIGHT if straight else GaitKind.CIRCLING,
                       float(gait.design.V_des), turn)
    kind = "straight" if straight else f"circling {'left' if turn > 0 else 'right'}"
    label = f"{kind}, V_des = {gait.design.V_des:.3g} m/s"
    return _from_gait(gait, None, sel, source, label)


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
        if problem.design.objective != "none" or problem.actuation.objective != "none":
            sel = GaitSelector(GaitKind.OPTIMUM)
        else:
            speeds = problem.speeds()
            sel = GaitSelector(GaitKind.STRAIGHT, float(speeds[np.argmin(np.abs(speeds - V_PREF))]))
    if sel.kind is GaitKind.STRAIGHT:
        design = _design_at(problem, sel.V_des)
        gait = solve_gait(problem.params(), design, _solver_options(problem))
        label = f"{problem.name}: straight, V_des = {design.V_des:.3g} m/s"
        return _from_gait(gait, problem, sel, where, label)
    if sel.kind is GaitKind.OPTIMUM and problem.actuation.objective != "none":
        return _actuation_optimum(problem, sel, where)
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


def _actuation_optimum(problem, sel, where) -> AnimatedGait:
    """The optimum of an ``actuation:`` problem, re-solved, as an AnimatedGait of its own
    model: the optimal spline coefficients go into ``params.values`` and the optimal feet
    and frequency into the design, so the simulation is the optimum's gait (the return
    check of :func:`~hexopt.app.animate.stride_frames` confirms it)."""
    import tempfile
    from dataclasses import replace
    from hexopt.app.runner import solve_actuation_problem
    from hexopt.design.actuation.model import COEFFICIENTS, RIGHT
    from hexopt.sim.simulator import section_to_state, state_to_section
    params, design = problem.params(), problem.designs()[0]
    with tempfile.TemporaryDirectory() as tmp:  # its export is checked and not kept
        res = solve_actuation_problem(problem, tmp)
    if not res.success:
        raise SolveError(f"{where}: the optimal control failed ({res.message}); there is no "
                         "optimum to animate")
    anlp, mdl = res.anlp, res.anlp.mdl
    p = anlp.p_at(res.x)
    view = mdl.layout.view(p)
    coef = {name: tuple(map(tuple, np.asarray(getattr(view, name), float)))
            for name in COEFFICIENTS + RIGHT if name in mdl.layout}
    params_opt = replace(params, values=coef)
    design_opt = replace(design, f_hz=float(view.f_hz),
                         feet=tuple(tuple(map(float, b)) for b in np.asarray(view.feet)))
    meas = res.nlp
    s0 = np.asarray(meas["touchdown_state"], float)
    T = list(meas["stance_durations_s"])
    T = T * 2 if len(T) == 1 else T
    x = state_to_section(s0)
    info = {"fixed_point": dict(zip(("v", "delta", "theta", "omega"), map(float, x))),
            "spectral_radius": res.recheck.get("spectral_radius"),
            "stable": res.recheck.get("margin", -1.0) > 0,
            "verification": "replayed from the exported schedules: " + res.message}
    label = (f"{problem.name}: optimal actuation ({res.objective}), "
             f"V_des = {design.V_des:.3g} m/s")
    return AnimatedGait(label, params_opt, design_opt, section_to_state(x), 1, float(sum(T)),
                        0.0, where, sel, info, model=mdl)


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
