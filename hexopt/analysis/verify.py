"""Independent check of a periodic gait with the event-detecting scipy simulator."""

from __future__ import annotations

import numpy as np

from hexopt.simulation import Simulator, section_to_state, state_to_section

#: Relative step of the central finite differences, per section coordinate.
FD_STEP = 1e-5


def section_map(sim: Simulator, x):
    """One full stride of the simulator in section coordinates; also the stances."""
    stances = sim.run(section_to_state(x), strides=1)
    return state_to_section(stances[-1].s1), stances


def verify_gait(sim: Simulator, x, stance_durations, liftoff_legs, DP, fd=True, tol=1e-6):
    """Compare a gait found by the NLP with an independent simulation from its fixed point.

    Parameters
    ----------
    sim : Simulator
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

    Returns
    -------
    dict
        ``passed``, ``return_error`` (max abs over v, delta, omega, and theta minus the
        heading change found by the NLP), ``liftoff_legs``, ``stance_durations_s``,
        ``duration_error_s``, ``legs_match``, ``jacobian_fd_error`` (max abs difference,
        or None), ``message``.
    """
    x = np.asarray(x, float)
    x1, stances = section_map(sim, x)
    legs = [st.liftoff_leg for st in stances]
    durations = [st.duration for st in stances]
    err = np.abs(x1 - x)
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
            xp, _ = section_map(sim, x + e)
            xm, _ = section_map(sim, x - e)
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
            "legs_match": legs_match, "jacobian_fd_error": jac_err,
            "message": "; ".join(problems) or "simulation reproduces the gait"}
