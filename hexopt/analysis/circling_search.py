"""Circling gaits and periodic orbits where the motion goes: kicked long runs, seeded
full-stride solves, and the grazing test at the end of a circling family.

The pieces serve the solve pipeline's circling search (:func:`circling_from_simulation`,
run at unstable straight gaits without a circling gait) and the paper's study of the
speeds between protocol I's circling families (:mod:`hexopt.paper.circling_gap`):

1. **Family ends** (:func:`family_end`, :func:`force_past_kink`).  The lifting leg's force
   of a family's last member is integrated on past pi/Omega (scipy, not the
   transcription) to see whether the liftoff time jumps (a grazing of the kink).
2. **Seeded search** (:func:`seeded_search`).  Full-stride gait solves started from
   touchdown states along a long simulation.
3. **Long runs** (:func:`kicked_run`, :func:`long_run`, :func:`settled_orbit`).  The
   straight gait is kicked in yaw rate and simulated; where the motion settles to a
   period-k orbit (k <= 12) that orbit is solved by multiple shooting over its 2k stances
   (:mod:`hexopt.analysis.multistride`).
"""

from __future__ import annotations

import math

import numpy as np

from hexopt.analysis.bifurcation import circling_family_law
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.analysis.multistride import solve_orbit
from hexopt.sim.verify import compiled_simulator
from hexopt.interrupt import check as check_interrupt
from hexopt.model.dynamics import mirror_state, model
from hexopt.params import Design, Params
from hexopt.results.records import SearchRecord, SearchStatus
from hexopt.sim.simulator import Simulator, Stance, section_to_state, state_to_section

#: Yaw-rate kick [rad/s] that starts the long runs off the straight gait.
KICK = 0.05
#: Stances shorter than this [pi/Omega] have shrunk to nothing (a leg force is negative
#: already at touchdown): the motion breaks down.
SHRUNK = 0.05


def force_past_kink(params: Params, design: Design, s0, sigma: int, leg: int,
                    span=(0.9, 2.2), n: int = 651) -> dict:
    """The axial force of one leg integrated through pi/Omega (no liftoff event).

    Parameters
    ----------
    s0 : array_like, shape (6,)
        Touchdown state of the stance.
    sigma : {1, -1}
        Tripod (left, right).
    leg : int
        Leg number 1-6 of the force to follow.
    span : (float, float)
        Times to sample, in units of pi/Omega.

    Returns
    -------
    dict
        ``t_over_half`` (samples), ``force_N``, the force at pi/Omega [N], the smallest
        force before it, whether it rises after the kink, and the next liftoff (first
        downward zero crossing after the force is positive again, over pi/Omega; None if
        not within ``span``).
    """
    mdl = model(params)
    p = mdl.layout.pack(params, design)
    half = math.pi / design.omega
    td = np.asarray(s0, float)[:3]
    j = (leg - 1) % 3

    def rhs(t, s):
        return np.asarray(mdl.rhs(s, t, td, sigma, p)).ravel()

    t_kink = half
    from scipy.integrate import solve_ivp  # lazily: scipy.integrate imports scipy.optimize
    sol1 = solve_ivp(rhs, (0.0, t_kink), s0, method="DOP853", rtol=1e-12, atol=1e-14,
                     dense_output=True)
    sol2 = solve_ivp(rhs, (t_kink, span[1] * half), sol1.y[:, -1], method="DOP853", rtol=1e-12,
                     atol=1e-14, dense_output=True)  # restart at the kink of the inputs
    ts = np.linspace(span[0], span[1], n) * half
    F = np.array([float(mdl.forces(sol1.sol(t) if t <= t_kink else sol2.sol(t), t, td, sigma, p)[j])
                  for t in ts])
    at = float(mdl.forces(sol1.y[:, -1], t_kink, td, sigma, p)[j])
    after = ts > t_kink
    # the next liftoff: the first downward zero crossing once the force is positive again
    up = np.nonzero(after & (F > 0))[0]
    down = np.nonzero((np.arange(n) > up[0]) & (F <= 0))[0] if up.size else np.zeros(0, int)
    return {"leg": leg, "t_over_half": (ts / half).tolist(), "force_N": F.tolist(),
            "force_at_kink_N": at, "min_force_before_N": float(F[~after].min()),
            "rises_after_kink": bool(F[after][0] > at),
            "next_liftoff_over_half": float(ts[down[0]] / half) if down.size else None}


def family_end(pitchfork_gait, v_range, da: float) -> dict:
    """The last member of the circling family in direction ``da`` and its grazing check."""
    f_hz = pitchfork_gait.design.f_hz  # protocol I: the frequency is fixed
    family, stop = circling_family_law(pitchfork_gait, lambda V: Design(V, f_hz), v_range, da=da)
    if not family:
        return {"amplitude_step": da, "stopped": str(stop), "status": stop.end.value, "n_family": 0}
    a, V, z, T, lift = family[-1]
    design = Design(V, f_hz)
    half = math.pi / design.omega
    k = int(np.argmax(T))  # the stance that reached pi/Omega
    s0 = np.r_[0.0, 0.0, 0.0, z]
    if k == 1:  # the right stance starts where the left one ends
        sim = Simulator(pitchfork_gait.params, design)
        s0 = sim.stance(s0, 1).s1
    leg = lift[k] + 1 + 3 * k
    return {"amplitude_step": da, "stopped": str(stop), "status": stop.end.value,
            "n_family": len(family),
            "last_amplitude_rad_s": a, "last_V_des": V,
            "durations_over_half": [t / half for t in T], "stance": "left" if k == 0 else "right",
            "force": force_past_kink(pitchfork_gait.params, design, s0, 1 if k == 0 else -1, leg)}


def kicked_run(params: Params, design: Design, fixed_point, strides: int) -> dict:
    """:func:`long_run` from a straight gait's fixed point (section coordinates) after a
    yaw-rate kick of :data:`KICK`."""
    x0 = np.asarray(fixed_point, float).copy()
    x0[3] += KICK
    return long_run(params, design, x0, strides)


def long_run(params: Params, design: Design, x0, strides: int, max_period: int = 12,
             stop_early: bool = True) -> dict:
    """Simulate ``strides`` strides from section state ``x0``; per-stride record.

    Returns the liftoff legs and durations (over pi/Omega) of every stance and the section
    state at each left touchdown, the smallest period (<= ``max_period`` strides) with
    which the last two states repeat to 1e-8, if any, the last strides' stances (seeds of
    :func:`~hexopt.analysis.multistride.solve_orbit`), and the mean heading change per
    stride over (about) the last 1000 strides, a whole number of periods [rad].

    With ``stop_early`` (and the compiled simulator) the run is simulated in chunks of
    :data:`CHUNK` strides and stops once it has settled on an attracting period-q orbit
    (:func:`settled_period`, q in :data:`STOP_EARLY_PERIODS`); the rest of the
    ``strides`` is that orbit repeated (:func:`_repeat_orbit`), so every returned array
    and number is that of the whole run to rounding: the orbit repeats to
    :data:`SETTLE_TOL` and perturbations shrink.  (The repeated strides' touchdown
    states keep the simulated period's position and heading, a gauge the orbit and gait
    solves drop; the section states' heading goes on turning.)  A run that does not
    settle is simulated stride for stride to the end, with the same floating-point
    operations as without ``stop_early``.  A run whose every stance of a chunk has shrunk
    below :data:`SHRUNK` of pi/Omega has broken down and stops there (``broken_down``;
    its motion is frozen in stances of zero length, so it has no period and no mean
    turn: both None).  ``simulated_strides`` says how many strides were integrated.
    """
    sim = Simulator(params, design)
    fast = compiled_simulator(sim)
    s = section_to_state(x0)
    half = math.pi / design.omega
    broken = False
    if fast is None or not stop_early:
        st = (fast or sim).run(s, strides=strides)
        S0 = np.array([a.s0 for a in st])
        dur = np.array([a.duration for a in st])
        legs = np.array([a.liftoff_leg for a in st])
        end, done = st[-1].s1, strides
    else:
        parts, sections, done, period, settling = [], [], 0, None, True
        while done < strides and period is None and not broken:
            arr = fast.run_arrays(s, min(CHUNK, strides - done))
            parts.append(arr)
            sections += [state_to_section(a) for a in arr.touchdown_states[0::2]]
            done += len(arr.durations) // 2
            s = arr.final_state
            # Every stance of the chunk has shrunk to nothing: the motion has broken down
            # (it stays frozen; its heading and period say nothing about a gait).
            broken = bool(arr.durations.max() < SHRUNK * half)
            if done < strides and settling:
                period = settled_period(fast, np.array(sections[-max_period - 2:]), arr,
                                        max_period)
                if period is not None and period not in STOP_EARLY_PERIODS:
                    period, settling = None, False  # simulate this one to the end
        S0 = np.concatenate([p.touchdown_states for p in parts])
        dur = np.concatenate([p.durations for p in parts])
        legs = np.concatenate([p.liftoff_legs for p in parts])
        end = s
        if period is not None:
            S0, dur, legs, theta_step = _repeat_orbit(S0, dur, legs, 2 * period, 2 * strides)
    X = np.array([state_to_section(a) for a in S0[0::2]])
    if done < strides and not broken:  # the heading goes on turning by the orbit's step
        q = period
        k = np.arange(done, strides)
        X[done:, 2] = X[done - q + (k - done) % q, 2] + ((k - done) // q + 1) * theta_step
    t0 = np.concatenate([[0.0], np.cumsum(dur)[:-1]])  # touchdown times [s]
    st = [Stance(1 if n % 2 == 0 else -1, float(t0[n]), float(dur[n]), int(legs[n]), S0[n],
                 S0[n + 1] if n + 1 < len(dur) else np.asarray(end, float))
          for n in range(len(dur))]
    legs = [[a.liftoff_leg, b.liftoff_leg] for a, b in zip(st[0::2], st[1::2])]
    T = np.array([[a.duration, b.duration] for a, b in zip(st[0::2], st[1::2])]) / half
    Y = X[:, [0, 1, 3]]
    period = None if broken else next(
        (q for q in range(1, max_period + 1) if len(Y) > q + 1
         and np.max(np.abs(Y[-2:] - Y[-2 - q:len(Y) - q])) < 1e-8), None)
    theta = X[:, 2]
    q = period or 1  # whole periods: theta oscillates within a period-k orbit
    window = q * (min(1000, len(theta) - 1) // q)
    return {"strides": strides, "section_states": X, "liftoff_legs": legs, "durations_over_half": T,
            "period": period, "theta_rad": theta, "last_stances": st[-2 * (period or 1):],
            "mean_turn_rad_per_stride": None if broken else
            float((theta[-1] - theta[-1 - window]) / window),
            "n_past_kink": int(np.sum(T > 1.0 + 1e-9)),
            "max_abs_turn_rate_rad_per_stride": float(np.max(np.abs(np.diff(theta)))),
            "liftoff_patterns": sorted({tuple(l) for l in legs}), "simulated_strides": done,
            "broken_down": broken}


#: Strides simulated between two checks whether a long run has settled.
CHUNK = 50
#: Periods [strides] of the settled orbits a run stops early on.  A period-k orbit
#: (k > 1) is simulated to the end: its multiple-shooting solve stops at a residual of
#: 1e-11, so its last digits (and the finite-difference check of its verification, noisy
#: at 1e-8) follow the seed, and the whole run's seed keeps them as they were.  Period-1
#: orbits seed gait solves that converge to the same digits from either seed.
STOP_EARLY_PERIODS = (1,)
#: A run has settled when (v, delta, omega) at the last two left touchdowns repeat one
#: period earlier to this (absolute; far below the 1e-8 of the period test, above the
#: rounding floor of a long run, ~1e-11 after 1000 strides as the position grows) ...
SETTLE_TOL = 1e-10
#: ... and the period map's nontrivial multipliers are below this in modulus
#: (finite differences), so the rest of the run stays on the orbit.
SETTLE_RHO = 0.99
#: Relative step of the finite-difference multipliers of :func:`settled_period`.
SETTLE_FD_STEP = 1e-6


def settled_period(sim, X, last, max_period: int = 12) -> int | None:
    """The period q of an attracting orbit a run has settled on, or None.

    Parameters
    ----------
    sim : CompiledSimulator
    X : ndarray, shape (n, 4)
        Section states (v, delta, theta, omega) at the run's left touchdowns.
    last : StrideArrays
        The run's last chunk (its ``final_state`` is the next left touchdown).
    max_period : int
        Longest period tried [strides].

    Returns
    -------
    int or None
        The smallest q <= ``max_period`` with which the last two states repeat to
        :data:`SETTLE_TOL` and whose q-stride map, by central differences in v, delta and
        omega from the next left touchdown (heading and position do not enter it), has every
        multiplier below :data:`SETTLE_RHO` with the orbit's own liftoff legs; else None.
    """
    Y = X[:, [0, 1, 3]]
    q = next((q for q in range(1, max_period + 1) if len(Y) > q + 1
              and np.max(np.abs(Y[-2:] - Y[-2 - q:len(Y) - q])) < SETTLE_TOL), None)
    if q is None or len(last.durations) < 2 * q:
        return None
    x = state_to_section(last.final_state)  # the next q strides repeat the last q
    legs = list(last.liftoff_legs[-2 * q:])
    J = np.empty((3, 3))
    try:
        for col, j in enumerate((0, 1, 3)):
            h = SETTLE_FD_STEP * max(1.0, abs(x[j]))
            ends = []
            for sign in (1.0, -1.0):
                xe = x.copy()
                xe[j] += sign * h
                arr = sim.run_arrays(section_to_state(xe), q)
                if list(arr.liftoff_legs) != legs:
                    return None  # a liftoff leg switches nearby: not a smooth orbit map
                ends.append(state_to_section(arr.final_state)[[0, 1, 3]])
            d = ends[0] - ends[1]
            d[1] = (d[1] + np.pi) % (2 * np.pi) - np.pi
            J[:, col] = d / (2 * h)
    except RuntimeError:  # a perturbed stride breaks down (or Ctrl-C inside CasADi)
        check_interrupt()
        return None
    return q if np.max(np.abs(np.linalg.eigvals(J))) < SETTLE_RHO else None


def _repeat_orbit(S0, dur, legs, period: int, n: int):
    """Stance arrays extended to ``n`` stances by repeating their last ``period`` stances.

    Touchdown states are those of the simulated period (their position and heading are a
    gauge the orbit solves drop); the heading step of one period [rad] is returned for
    the section states.
    """
    m = len(dur)
    k = np.arange(m, n)
    base = m - period + (k - m) % period
    theta_step = S0[m - period, 2] - S0[m - 2 * period, 2]
    return (np.concatenate([S0, S0[base]]), np.concatenate([dur, dur[base]]),
            np.concatenate([legs, legs[base]]), theta_step)


def settled_orbit(params: Params, design: Design, run: dict, options: SolverOptions) -> dict:
    """The periodic orbit a :func:`long_run` settled to, solved and verified (a record).

    Seeded by the run's last period; twice ``options.intervals`` per stance, since some
    stances last nearly 2 pi/Omega.
    """
    last = run["last_stances"]
    return solve_orbit(params, design, last[0].s0, [s.duration for s in last],
                       [s.liftoff_leg for s in last],
                       SolverOptions(intervals=2 * options.intervals)).to_dict()


def seeded_search(params: Params, design: Design, run: dict, n_seeds: int,
                  options: SolverOptions) -> dict:
    """Full-stride gait solves from ``n_seeds`` touchdown states of a long run.

    Seeds are spread over the run, plus up to ``n_seeds`` strides that have a stance past
    the kink (spread over those too).  Returns the number of solves, the verified gaits
    found (straight ones counted separately), and a tally of the failures by
    :class:`~hexopt.results.records.GaitStatus` value.
    """
    X, T = run["section_states"], run["durations_over_half"]
    half = math.pi / design.omega
    spread = np.linspace(0, len(X) - 1, n_seeds).astype(int)
    past = np.nonzero(np.any(T > 1.0, axis=1))[0]
    past = past[np.linspace(0, len(past) - 1, min(n_seeds, len(past))).astype(int)] if past.size else past
    seeds = sorted(set(spread.tolist()) | set(past.tolist()))
    circling, straight, failures = [], 0, {}
    for k in seeds:
        x = X[k].copy()
        x[2] = 0.0
        g = solve_gait(params, design, options, formulation="full",
                       initial_state=section_to_state(x), initial_durations=list(T[k] * half))
        if not g.success:
            key = g.status.value
            failures[key] = failures.get(key, 0) + 1
        elif abs(g.delta_theta) < 1e-6:
            straight += 1
        elif not any(abs(g.delta_theta - c["delta_theta_rad"]) < 1e-6 for c in circling):
            circling.append({"delta_theta_rad": g.delta_theta, "liftoff_legs": list(g.liftoff_legs),
                             "durations_over_half": (np.asarray(g.stance_durations) / half).tolist(),
                             "spectral_radius": g.spectral_radius, "seed_stride": int(k)})
    return {"n_solves": len(seeds), "circling_gaits": circling, "straight_gaits": straight,
            "failures": failures}


def real_eigenvalue_above_1(gait: dict) -> bool:
    """Whether a gait record (solution.json) has a real nontrivial eigenvalue above 1."""
    ev = [e for i, e in enumerate(gait["eigenvalues"]) if i != gait["trivial_eigenvalue_index"]]
    return any(abs(im) < 1e-9 and re > 1 for re, im in ev)


def unstable_without_circling(gaits) -> tuple[list, list]:
    """Straight gait records (solution.json) with a real eigenvalue above 1: all of them,
    and those at whose V_des no circling gait is among ``gaits``."""
    ok = [g for g in gaits if g.get("success")]
    circ = {round(g["V_des"], 9) for g in ok if not g.get("symmetric", True)}
    unstable = [g for g in ok if g.get("symmetric", True) and real_eigenvalue_above_1(g)]
    return unstable, [g for g in unstable if round(g["V_des"], 9) not in circ]


def circling_from_simulation(params: Params, design: Design, straight_fixed_point,
                             options: SolverOptions, strides: int = 3000) -> dict:
    """Look for the circling gaits of an unstable straight gait where the motion goes.

    The straight gait (section state ``straight_fixed_point``) is kicked by :data:`KICK`
    in yaw rate and simulated for ``strides``.  If the motion settles to a period-1 orbit
    that turns, that stride seeds a full-stride gait solve (liftoff legs and kink nodes
    from the simulation), and its mirror image (the reflected right-touchdown state)
    seeds the other one; if it settles to a period-k orbit, that orbit is solved with
    :func:`~hexopt.analysis.multistride.solve_orbit`.

    Returns
    -------
    dict
        ``record`` (a :class:`~hexopt.results.records.SearchRecord`: what the run did,
        ``period``, ``mean_turn_rad_per_stride``, liftoff legs, ``status``), ``gaits``
        (verified circling :class:`Gait` objects, 0-2) and ``orbit`` (a period-k record,
        or None).
    """
    base = {"V_des": design.V_des, "f_hz": design.f_hz, "strides": strides, "kick_rad_s": KICK}
    try:
        run = kicked_run(params, design, straight_fixed_point, strides)
    except RuntimeError as exc:  # the simulator found a stance with no liftoff
        check_interrupt()
        return {"record": SearchRecord(**base, period=None, mean_turn_rad_per_stride=None,
                                       liftoff_patterns=(), n_stances_past_kink=None,
                                       status=SearchStatus.BREAKS_DOWN,
                                       message=f"the simulated motion breaks down: {exc}"),
                "gaits": [], "orbit": None}
    rec = dict(base, period=run["period"], mean_turn_rad_per_stride=run["mean_turn_rad_per_stride"],
               liftoff_patterns=tuple(tuple(p) for p in run["liftoff_patterns"]),
               n_stances_past_kink=run["n_past_kink"])
    gaits, orbit = [], None
    half = math.pi / design.omega
    if run["broken_down"]:
        return {"record": SearchRecord(**rec, status=SearchStatus.BREAKS_DOWN,
                                       message=f"the simulated motion breaks down within "
                                               f"{run['simulated_strides']} strides: every "
                                               "stance shrinks to nothing (a leg force is "
                                               "already negative at touchdown)"),
                "gaits": [], "orbit": None}
    if run["period"] == 1 and max(st.duration for st in run["last_stances"]) < SHRUNK * half:
        # the motion is frozen in stances of (numerically) zero length: a breakdown that
        # repeats, no stride of a gait to seed a solve from (those solves only fail, at
        # Ipopt's iteration limit, seconds each)
        return {"record": SearchRecord(**rec, status=SearchStatus.NO_VERIFIED_GAIT,
                                       message="settled to a period-1 orbit, but its stances "
                                               "shrink to nothing: no gait stride to solve "
                                               "from"),
                "gaits": [], "orbit": None}
    if run["period"] == 1:
        left, right = run["last_stances"]
        seeds = [(left.s0, [left.duration, right.duration], [left.liftoff_leg, right.liftoff_leg]),
                 # the mirror image starts where this one's right stance does
                 (np.array(mirror_state(right.s0)), [right.duration, left.duration],
                  [right.liftoff_leg - 3, left.liftoff_leg + 3])]
        for s0, T, lg in seeds:
            x = state_to_section(s0)
            s = section_to_state(np.r_[x[:2], 0.0, x[3]])  # theta0 = 0 gauge
            g = solve_gait(params, design, options, formulation="full", initial_state=s,
                           initial_durations=T, initial_legs=lg)
            if g.success and abs(g.delta_theta) > 1e-6 and \
                    not any(abs(g.delta_theta - h.delta_theta) < 1e-6 for h in gaits):
                gaits.append(g)
        if gaits:
            status = SearchStatus.CIRCLING
            msg = f"settled to a period-1 orbit; {len(gaits)} verified circling gait(s)"
        else:
            status = SearchStatus.NO_VERIFIED_GAIT
            msg = "settled to a period-1 orbit, but no verified circling gait"
    elif run["period"]:
        orbit = settled_orbit(params, design, run, options)
        status = SearchStatus.PERIODIC_ORBIT
        msg = f"settled to a period-{run['period']} orbit ({orbit['message']})"
    elif run["durations_over_half"][-10:].max() < SHRUNK:
        status = SearchStatus.BREAKS_DOWN
        msg = ("the simulated motion breaks down: stances shrink to nothing (a leg "
               "force is already negative at touchdown)")
    else:
        status = SearchStatus.NO_PERIOD
        msg = f"no period <= 12 strides after {strides} strides"
    return {"record": SearchRecord(**rec, status=status, message=msg), "gaits": gaits,
            "orbit": orbit}
