"""Stride animations: which gait, and what to draw at every frame (``hexopt animate``).

This module is the data side; :mod:`hexopt.plots.animation` draws.  It imports no
Matplotlib until :func:`animate` hands the frames to the drawing module.

The pipeline
------------
1. **Which gait** (:func:`~hexopt.app.animate_gaits.load_gait`, re-exported here).  FILE is
   a ``solution.json`` of ``hexopt solve`` (or its folder) or a YAML problem file; a selector
   ``straight@V``, ``circling@V``, ``circling-@V``, ``orbit@V`` or ``optimum`` names the gait
   (:mod:`hexopt.app.animate_gaits`).  A gait that failed or did not pass verification is
   refused with :class:`~hexopt.errors.SolveError`.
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

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from hexopt.app.animate_gaits import (SELECTOR_HELP, SPEED_MATCH, AnimatedGait, GaitKind,
                                      GaitSelector, gait_panel, shown_path, load_gait)
from hexopt.errors import ParameterError, SolveError
from hexopt.params import mirror_feet

__all__ = ["AnimatedGait", "GaitKind", "GaitSelector", "SELECTOR_HELP", "SPEED_MATCH",
           "StrideFrames", "Timing", "animate", "animate_gait", "gait_panel", "load_gait",
           "sidecar_path", "stride_frames"]

#: Default number of strides drawn.
DEFAULT_STRIDES = 3
#: Default slow-down: one second of model time lasts this many seconds of video.
DEFAULT_SLOW = 20.0
#: Default video frame rate [frames per second].
DEFAULT_FPS = 20
#: The simulation must come back to the gait's section state to this: the verification's
#: measure (max over v, delta, omega and theta less the heading change of |change| / max(1,
#: |x|)), ten times its tolerance, since the verification may have used the compiled twin of
#: the simulator while the frames come from scipy.
RETURN_TOL = 1e-5
#: Formats the drawing module can write.
FORMATS = ("gif", "mp4")
#: Camera modes: "follow" keeps the body centred, "fixed" shows the whole path.
CAMERAS = ("follow", "fixed")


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
        How far one period of the simulation is from closing (the measure of
        :data:`RETURN_TOL`); None when a perturbation comes first.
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
    """Return error one period (k strides) on from the start: max over (v, delta, theta less
    the period's heading change, omega) of |change| / max(1, |x|), from the state reached
    (before any perturbation at that touchdown)."""
    from hexopt.sim.simulator import state_to_section
    k = gait.period_strides
    x0 = state_to_section(res.touchdown_states[0])
    diff = state_to_section(res.liftoff_states[2 * k - 1]) - x0
    diff[2] -= gait.delta_theta_period
    diff[1:3] = (diff[1:3] + math.pi) % (2 * math.pi) - math.pi
    return float(np.max(np.abs(diff) / np.maximum(1.0, np.abs(x0))))


def stride_frames(gait: AnimatedGait, strides=DEFAULT_STRIDES, *, fps=DEFAULT_FPS,
                  slow=DEFAULT_SLOW, perturbation=None, duration=None) -> tuple[StrideFrames, Timing]:
    """Simulate ``gait`` from its fixed point and sample what to draw at the frame times.

    Parameters
    ----------
    gait : AnimatedGait
    strides : int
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
                        samples=2, perturbation=pert, model=gait.model)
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
    from hexopt.sim.simulator import Simulator
    sim = Simulator(gait.params, gait.design, model=gait.model)
    mdl = sim.model
    p = sim.p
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
            S.T, taus[None, :], s0[:3], sigma, p))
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
    t_start = time.perf_counter()
    fmt = _checked_format(camera, out, fmt)  # before any solve
    first = load_gait(file, gait, overrides)
    panels = [first]
    if compare is not None:
        f2, s2 = _compare_target(compare, file)
        panels.append(load_gait(f2, s2, overrides if Path(f2) == Path(file) else ()))
    panels = _labelled(panels, labels)
    if out is None:
        out = _default_path(file, panels, fmt, overrides)
    return _render(panels, out, fmt, t_start, strides=strides, slow=slow, fps=fps,
                   camera=camera, perturb=perturb, dpi=dpi, title=title)


def animate_gait(gait, out, *, compare=None, strides=DEFAULT_STRIDES, slow=DEFAULT_SLOW,
                 fps=DEFAULT_FPS, camera="follow", perturb=None, dpi=72, title=None,
                 labels=None) -> dict:
    """:func:`animate` for gaits already solved in Python (no problem file).

    Parameters
    ----------
    gait : Gait
        A verified straight or circling gait (:func:`~hexopt.analysis.gait.solve_gait`,
        :func:`~hexopt.analysis.bifurcation.circling_at`) of the paper's model.
    out : str or Path
        The animation file (.gif, or .mp4 where ffmpeg exists).
    compare : Gait, optional
        A second gait drawn beside the first over the same model time.
    strides, slow, fps, camera, perturb, dpi, title, labels
        As for :func:`animate`.

    Returns
    -------
    dict
        The sidecar document (:func:`animate`).
    """
    t_start = time.perf_counter()
    out = Path(out)
    fmt = _checked_format(camera, out, None)
    panels = _labelled([gait_panel(g) for g in ([gait] if compare is None else [gait, compare])],
                       labels)
    return _render(panels, out, fmt, t_start, strides=strides, slow=slow, fps=fps,
                   camera=camera, perturb=perturb, dpi=dpi, title=title)


def _checked_format(camera, out, fmt) -> str:
    """The animation format (``fmt``, else from the suffix of ``out``, else gif), refused
    with :class:`~hexopt.errors.ParameterError` like a bad ``camera`` before any work."""
    from hexopt.plots.animation import mp4_available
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
    return fmt


def _labelled(panels, labels):
    """``panels`` with the titles ``labels`` (None: their own)."""
    if labels is None:
        return panels
    if len(labels) != len(panels):
        raise ParameterError("labels", labels, f"{len(panels)} panel title(s)")
    return [replace(g, label=str(lab)) for g, lab in zip(panels, labels)]


def _render(panels, out, fmt, t_start, *, strides, slow, fps, camera, perturb, dpi, title):
    """Frames, the animation file and its sidecar for the loaded ``panels``."""
    from hexopt.plots.animation import render_animation
    from hexopt.results.io import write_json_atomic
    t_solved = time.perf_counter()
    frames0, timing = stride_frames(panels[0], strides, fps=fps, slow=slow, perturbation=perturb)
    frames = [frames0] + [stride_frames(g, strides, fps=fps, slow=slow, perturbation=perturb,
                                        duration=timing.duration)[0] for g in panels[1:]]
    t_framed = time.perf_counter()
    out = Path(out)
    if out.suffix.lower() != f".{fmt}":
        out = out.with_name(out.name + f".{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = render_animation(frames, timing, out, camera=camera, fmt=fmt, dpi=dpi, title=title)
    t_end = time.perf_counter()
    doc = {"path": shown_path(out), "format": fmt, "bytes": out.stat().st_size, **timing.to_dict(),
           "strides": int(strides), "camera": camera,
           "perturbation": None if perturb is None else _plain_perturbation(perturb),
           "gaits": [dict(g.identity(), return_error=f.return_error,
                          perturbation_time_s=f.perturbation_time) for g, f in zip(panels, frames)],
           "force_scale_m_per_N": meta.get("force_scale_m_per_N"),
           "time_s": {"gaits": t_solved - t_start, "frames": t_framed - t_solved,
                      "render": t_end - t_framed, "total": t_end - t_start}}
    side = sidecar_path(out)
    doc["sidecar"] = shown_path(side)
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


def _default_path(file, panels, fmt, overrides=()) -> Path:
    path = Path(file)
    if path.is_dir():
        root = path
    elif path.suffix.lower() == ".json":
        root = path.parent
    else:
        from hexopt.app.problem import load_problem
        root = load_problem(path, overrides).default_out_dir()
    name = "_vs_".join(g.selector.slug for g in panels)
    return root / "animate" / f"{name}.{fmt}"

