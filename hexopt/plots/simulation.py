"""Figures of simulated and design trajectories (Figs. 5, 6, 7, 9, 10 of the paper).

Every function takes computed data (arrays or a
:class:`~hexopt.app.simulate.SimulationResult`, read by attribute only) and returns a
:class:`matplotlib.figure.Figure`; nothing here computes physics.  The Agg backend is used
so that figures can be written without a display.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

LEG_STYLES = ("-", "--", "-.")  # front, middle, hind leg of a tripod (as in Fig. 15)
LEG_NAMES = ("front (1)", "middle (2)", "hind (3)")
HALF_COLORS = ("tab:blue", "tab:red")  # left, right half-stride


def save_figure(fig, path, dpi=150) -> Path:
    """Write ``fig`` to ``path`` (PNG unless the suffix says otherwise) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_design_path(t, x, y, V_des):
    """Fig. 5: the nominal COM path of eq. (9) over one stride.

    Parameters
    ----------
    t, x, y : ndarray, shape (2, n)
        Time [s] and COM position [m] of the left (row 0) and right (row 1) half-strides.
    V_des : float
        Desired speed [m/s] (for the title and the y - V t panel).
    """
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 4.2), gridspec_kw={"width_ratios": (1, 1.4)})
    for j, name in enumerate(("left stance (legs 1-3)", "right stance (legs 4-6)")):
        a.plot(1e3 * x[j], 1e2 * y[j], color=HALF_COLORS[j], label=name)
        b.plot(t[j], 1e3 * x[j], color=HALF_COLORS[j])
        b.plot(t[j], 1e3 * (y[j] - V_des * t[j]), color=HALF_COLORS[j], ls="--")
    a.plot(1e3 * x[0, 0], 1e2 * y[0, 0], "ko", ms=4)
    a.set(xlabel="x (lateral) [mm]", ylabel="y (fore-aft) [cm]", title="COM path (x, y)")
    a.legend(loc="upper left", fontsize=8)
    b.plot([], [], "k-", label="x")
    b.plot([], [], "k--", label=r"$y - V_{des} t$")
    b.axhline(0, color="0.7", lw=0.6)
    b.set(xlabel="t [s]", ylabel="[mm]", title="COM displacement vs time")
    b.legend(fontsize=8)
    fig.suptitle(f"Fig. 5: nominal COM path of eq. (9), V_des = {V_des:g} m/s (yaw neglected)")
    fig.tight_layout()
    return fig


def plot_inputs(tau, d, l, V_des, omega, k):
    """Fig. 6: hip positions d_i(t) and unstressed leg lengths l_i(t) of legs 1-3.

    Parameters
    ----------
    tau : ndarray, shape (n,)
        Stance time [s].
    d, l : ndarray, shape (3, n)
        Inputs of legs 1-3 [m].
    V_des, omega, k : float
        Desired speed [m/s], Omega [rad/s], leg stiffness [N/m] (title only).
    """
    fig, (a, b) = plt.subplots(2, 1, figsize=(6.5, 6.5), sharex=True)
    for i in range(3):
        a.plot(tau, 1e2 * d[i], ls=LEG_STYLES[i], color="k", label=f"$d_{i + 1}$ {LEG_NAMES[i]}")
        b.plot(tau, 1e2 * l[i], ls=LEG_STYLES[i], color="k", label=f"$l_{i + 1}$ {LEG_NAMES[i]}")
    a.axhline(0, color="0.7", lw=0.6)
    a.set(ylabel=r"hip position $d_i$ [cm]")
    b.set(ylabel=r"unstressed length $l_i$ [cm]", xlabel=r"time since touchdown $t$ [s]")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    fig.suptitle(f"Fig. 6: inputs, V_des = {V_des:g} m/s, "
                 f"$\\Omega$ = {omega / np.pi:.3g}$\\pi$ rad/s, k = {k:g} N/m")
    fig.tight_layout()
    return fig


def _stance_bands(ax, result):
    """Shade the left stances."""
    for t0, T, sg in zip(result.touchdown_times, result.durations, result.sigma):
        if sg > 0:
            ax.axvspan(t0, t0 + T, color="0.93", lw=0)


def plot_steady_gait(result):
    """Fig. 7: (a) V_x, V_y, theta, omega vs time; (b) COM path and (V_e1, V_e2).

    Parameters
    ----------
    result : SimulationResult
        A few strides of a steady gait.
    """
    fig = plt.figure(figsize=(10, 7.5), layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=(1.5, 1))
    s, t = result.state, result.t
    rows = ((s[:, 3], r"$V_x$ [m/s]"), (s[:, 4], r"$V_y$ [m/s]"),
            (s[:, 2], r"$\theta$ [rad]"), (s[:, 5], r"$\omega$ [rad/s]"))
    axes = left.subplots(4, 1, sharex=True)
    for ax, (val, lab) in zip(axes, rows):
        _stance_bands(ax, result)
        ax.plot(t, val, "k")
        ax.set_ylabel(lab)
    axes[-1].set_xlabel("t [s]  (shaded: left stance)")
    left.suptitle("(a) COM velocity, yaw angle and yaw rate")
    a, b = right.subplots(2, 1)
    a.plot(1e2 * s[:, 0], 1e2 * s[:, 1], "k")
    a.set(xlabel="x [cm]", ylabel="y [cm]", title="COM path")
    b.plot(result.V_e1, result.V_e2, "k")
    b.set(xlabel=r"$V_{e1}$ [m/s]", ylabel=r"$V_{e2}$ [m/s]", title="body-frame COM velocity")
    right.suptitle("(b)")
    fig.suptitle("Fig. 7: steady gait at the preferred speed (V_des = "
                 f"{result.design.V_des:g} m/s, f = {result.design.f_hz:g} Hz)")
    return fig


def plot_perturbation(result, title=None):
    """Figs. 9-10: (x, y) path and (V_e1, V_e2) phase plane around a perturbation.

    The part before the perturbation is grey, the transient after it coloured by time,
    the last two strides black (the limit cycle reached); arrows mark the perturbation.

    Parameters
    ----------
    result : SimulationResult
        With ``perturbation`` and ``perturbation_index`` set.
    title : str, optional
    """
    p, i = result.perturbation, result.perturbation_index
    s = result.state
    x, y, v1, v2 = 1e2 * s[:, 0], 1e2 * s[:, 1], result.V_e1, result.V_e2
    i = 0 if i is None else i
    last = np.flatnonzero(result.stance >= max(len(result.durations) - 4, 0))[0]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5))
    cmap = plt.get_cmap("viridis")
    for ax, u, w in ((a, x, y), (b, v1, v2)):
        ax.plot(u[:i + 1], w[:i + 1], color="0.6", lw=1.0, label="before")
        seg = np.arange(i, last + 1)
        n = max(len(seg) - 1, 1)
        for j0 in range(i, last, 20):  # colour the transient by time, in short pieces
            j1 = min(j0 + 21, last + 1)
            ax.plot(u[j0:j1], w[j0:j1], color=cmap((j0 - i) / n), lw=0.9)
        ax.plot(u[last:], w[last:], color="k", lw=1.4, label="last 2 strides")
    for ax, u, w in ((a, x, y), (b, v1, v2)):
        ax.plot(u[i], w[i], "r*", ms=11, zorder=5, label="perturbation")
        # arrow from the side of the axes away from the point, in screen offsets
        right, top = u[i] > np.mean(ax.get_xlim()), w[i] > np.mean(ax.get_ylim())
        ax.annotate("", xy=(u[i], w[i]), xytext=(-45 if right else 45, -35 if top else 35),
                    textcoords="offset points", zorder=6,
                    arrowprops={"arrowstyle": "-|>", "color": "r", "lw": 1.5})
    if i > 0:  # the velocity jumps: dotted line from the state before to the state after
        b.plot([v1[i - 1], v1[i]], [v2[i - 1], v2[i]], "r:", lw=1.2)
    a.set(xlabel="x [cm]", ylabel="y [cm]", title="COM path")
    b.set(xlabel=r"$V_{e1}$ [m/s]", ylabel=r"$V_{e2}$ [m/s]",
          title=r"body-frame velocity $(V_{e1}, V_{e2})$")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, result.strides - (p.stride if p else 0)))
    fig.colorbar(sm, ax=b, label="strides after the perturbation")
    a.legend(fontsize=8, loc="best")
    if title is None and p is not None:
        num = {"theta": 9, "xdot": 10}.get(p.variable)
        sym = {"theta": r"$\theta$", "xdot": r"$\dot x$", "ydot": r"$\dot y$",
               "thetadot": r"$\dot\theta$"}[p.variable]
        title = (f"Fig. {num}: " if num else "") + \
            f"{sym} multiplied by {p.factor:g} at the touchdown of stride {p.stride}"
    fig.suptitle(title or "simulated trajectory")
    fig.tight_layout()
    return fig


def plot_trajectory(result):
    """Overview of a simulation: states, leg forces, inputs, moments, phase plane."""
    fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex="col")
    t, s = result.t, result.state
    _ = [_stance_bands(a, result) for a in ax[:, 0]]
    ax[0, 0].plot(t, s[:, 3], label=r"$\dot x$")
    ax[0, 0].plot(t, s[:, 4], label=r"$\dot y$")
    ax[0, 0].set(ylabel="COM velocity [m/s]")
    ax[0, 0].legend(fontsize=8)
    ax[1, 0].plot(t, s[:, 2], "k")
    ax[1, 0].set(ylabel=r"$\theta$ [rad]")
    ax2 = ax[1, 0].twinx()
    ax2.plot(t, s[:, 5], color="tab:orange", lw=0.8)
    ax2.set_ylabel(r"$\omega$ [rad/s]", color="tab:orange")
    ax[2, 0].plot(t, 1e3 * result.M, "k")
    ax[2, 0].set(ylabel="COM moment [mN m]", xlabel="t [s]  (shaded: left stance)")
    for leg in range(6):
        kw = {"ls": LEG_STYLES[leg % 3], "color": HALF_COLORS[leg // 3]}
        ax[0, 1].plot(t, 1e3 * result.F[:, leg], label=f"leg {leg + 1}", **kw)
        ax[1, 1].plot(t, 1e2 * result.d[:, leg], **kw)
        ax[2, 1].plot(t, 1e2 * result.l[:, leg], **kw)
    ax[0, 1].axhline(0, color="0.7", lw=0.6)
    ax[0, 1].set(ylabel="axial leg force F [mN]")
    ax[0, 1].legend(fontsize=7, ncol=2)
    ax[1, 1].set(ylabel=r"$d_i$ [cm]")
    ax[2, 1].set(ylabel=r"$l_i$ [cm]", xlabel="t [s]")
    fig.suptitle(f"simulation: V_des = {result.design.V_des:g} m/s, f = {result.design.f_hz:g} Hz, "
                 f"{result.strides} strides; {result.message}")
    fig.tight_layout()
    return fig
