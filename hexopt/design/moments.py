"""Leg moments of a gait about the COM and about the coxa-femur joints (Sect. 4.3, Fig. 15).

The moments are evaluated on the event-detecting simulation of the gait (not on the NLP's
shooting nodes), so they double as an independent check of the NLP's moment objectives in
:mod:`hexopt.design.objectives`.  The moment of leg i about the COM is d_i e2 x F_i (eq. 13);
about its joint J_i = r + R(theta) c_i (c_i = ``Params.joints``, mirrored for legs 4-6) it is
(hip - J_i) x F_i, since the axial force acts along the leg through the hip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexopt.model.dynamics import model
from hexopt.sim.simulator import Simulator
from hexopt.sim.verify import compiled_simulator


@dataclass(frozen=True)
class MomentSeries:
    """Moments of the three legs of one stance tripod, sampled over the stance.

    Attributes
    ----------
    tau : ndarray, shape (n,)
        Stance time since touchdown [s].
    sigma : int
        +1 left tripod (legs 1-3), -1 right tripod (legs 4-6).
    M_com : ndarray, shape (n, 3)
        Moment of each leg's force about the COM [N m] (counter-clockwise positive).
    M_joint : ndarray, shape (n, 3)
        Moment about each leg's coxa-femur joint [N m].
    F : ndarray, shape (n, 3)
        Axial leg forces [N].
    """

    tau: np.ndarray
    sigma: int
    M_com: np.ndarray
    M_joint: np.ndarray
    F: np.ndarray

    @property
    def legs(self) -> list[int]:
        return [1, 2, 3] if self.sigma > 0 else [4, 5, 6]

    @property
    def total_com(self) -> np.ndarray:
        """Summed COM moment of the tripod [N m], shape (n,)."""
        return self.M_com.sum(axis=1)

    @property
    def total_joint(self) -> np.ndarray:
        """Summed coxa-femur moment of the tripod [N m], shape (n,)."""
        return self.M_joint.sum(axis=1)


def simpson(y, x):
    """Simpson's rule of samples ``y`` at ``x``.

    An odd number of evenly spaced samples (what :func:`stance_moments` records) takes the
    composite rule h/3 (y0 + 4 y1 + 2 y2 + ... + yn) here; any other grid goes to
    ``scipy.integrate.simpson``, imported only then (scipy.integrate costs half a second
    of imports).
    """
    y, x = np.asarray(y, float), np.asarray(x, float)
    n = x.size
    if n >= 3 and n % 2 == 1:
        h = (x[-1] - x[0]) / (n - 1)
        if np.allclose(np.diff(x), h, rtol=1e-9, atol=0.0):
            return h / 3.0 * (y[0] + y[-1] + 4.0 * y[1:-1:2].sum() + 2.0 * y[2:-1:2].sum())
    from scipy.integrate import simpson as _simpson
    return _simpson(y, x=x)


def stance_moments(gait, samples: int = 201) -> list[MomentSeries]:
    """Moments over the two stances of one stride of ``gait`` (left, then right).

    Parameters
    ----------
    gait : Gait
        A found gait (``gait.success``); simulated from its touchdown state.
    samples : int
        Samples per stance (odd numbers suit Simpson's rule).
    """
    if not gait.success:
        raise ValueError(f"gait at V_des = {gait.design.V_des} was not found: {gait.message}")
    params = gait.params
    # the C twin of the reference simulator where gcc is there (the same DOP853 scheme and
    # tolerances; sample states agree to about 1e-12), else scipy's
    sim = Simulator(params, gait.design)
    sim = compiled_simulator(sim) or sim
    mdl = model(params)
    p = mdl.layout.pack(params, gait.design)  # its joints entries are params.joints
    out = []
    for st in sim.run(gait.touchdown_state(), strides=1, samples=samples):
        tau = st.t - st.t0
        n = tau.size
        res = mdl.outputs.map(n)(st.s.T, tau[None, :], st.s0[:3], float(st.sigma), p)
        F, _, _, Mc, Mj = (np.asarray(r).T for r in res[:5])
        out.append(MomentSeries(tau, st.sigma, Mc, Mj, F))
    return out


def moment_summary(gait, samples: int = 401) -> dict:
    """Moment measures of one stride, from the simulation.

    Returns
    -------
    dict
        ``cost_N2m2s``: stride integral of the summed squared coxa-femur moments
        [N^2 m^2 s] (Simpson's rule on ``samples`` points per stance);
        ``rms_joint_N_m``: sqrt(cost / (3 stride period)), the RMS moment per leg;
        ``peak_joint_N_m``: max |M_joint| over legs and time; ``peak_joint_per_leg_N_m``
        (legs 1-3, max over both stances of the leg and its mirror image);
        ``cost_com_N2m2s`` and ``peak_com_N_m``: the same about the COM;
        ``rms_joint_per_leg_N_m`` (legs 1-3).
    """
    series = stance_moments(gait, samples)
    cost = sum(simpson(np.sum(s.M_joint ** 2, axis=1), x=s.tau) for s in series)
    cost_com = sum(simpson(np.sum(s.M_com ** 2, axis=1), x=s.tau) for s in series)
    per_leg = sum(np.array([simpson(s.M_joint[:, i] ** 2, x=s.tau) for i in range(3)])
                  for s in series)
    T = gait.stride_period
    peak_leg = np.max([np.max(np.abs(s.M_joint), axis=0) for s in series], axis=0)
    return {"cost_N2m2s": float(cost), "rms_joint_N_m": float(np.sqrt(cost / (3 * T))),
            "peak_joint_N_m": float(peak_leg.max()),
            "peak_joint_per_leg_N_m": [float(v) for v in peak_leg],
            "rms_joint_per_leg_N_m": [float(v) for v in np.sqrt(per_leg / T)],
            "cost_com_N2m2s": float(cost_com),
            "peak_com_N_m": float(max(np.abs(s.M_com).max() for s in series))}


def cancellation(series: MomentSeries) -> float:
    """How much the legs' COM moments cancel over a stance, in [0, 1].

    1 - int |sum_i M_i| dt / int sum_i |M_i| dt: 0 when all legs turn the body the same way
    at every instant, near 1 when they oppose each other.
    """
    num = simpson(np.abs(series.total_com), x=series.tau)
    den = simpson(np.sum(np.abs(series.M_com), axis=1), x=series.tau)
    return float(1.0 - num / den) if den > 0 else 0.0
