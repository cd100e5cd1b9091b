"""Branch figures (the paper's Figs. 11 and 13) from solution documents.

Data in, figure out: every function takes ``solution.json``-style dicts.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MARK = {"pitchfork": "o", "fold": "s", "flip": "v", "neimark-sacker": "D", "unknown": "x"}


def _straight(doc):
    return [g for g in doc["gaits"] if g.get("success") and g.get("symmetric", True)]


def _column(axes, doc, law, title):
    """Frequency law; delta vs <v>; eigenvalue moduli vs <v> (one column of Fig. 11)."""
    gaits = _straight(doc)
    vd = np.array([g["V_des"] for g in doc["gaits"] if g.get("symmetric", True)])
    v = np.array([g["mean_speed"] for g in gaits])
    delta = np.array([g["fixed_point"]["delta"] for g in gaits])
    mods = np.array([sorted(np.hypot(*np.array(g["eigenvalues"]).T))[::-1] for g in gaits])
    stable = np.array([bool(g["stable"]) for g in gaits], dtype=bool)  # empty: no gait
    ax = axes[0]
    if ax is not None:  # the frequency law (not drawn in Fig. 13)
        grid = np.linspace(vd.min(), vd.max(), 200) if vd.size else np.linspace(0.1, 0.6, 200)
        ax.plot(grid, law(grid), "k-")
        ax.set(xlabel="$V_{des}$ [m/s]", ylabel="f [Hz]", title=title)
    ax = axes[1]
    ax.plot(v[stable], delta[stable], "b.", label="stable")
    ax.plot(v[~stable], delta[~stable], "r.", label="unstable")
    circ = [g for g in doc["gaits"] if g.get("success") and not g.get("symmetric", True)]
    if circ:
        ax.plot([g["mean_speed"] for g in circ], [g["fixed_point"]["delta"] for g in circ],
                "g+", label="circling")
    for b in doc.get("bifurcations", []):
        ax.plot(b["mean_speed"], np.interp(b["mean_speed"], v, delta) if v.size else 0,
                MARK.get(b["type"], "x"), mfc="none", mec="k", ms=8)
    ax.set(xlabel="<v> [m/s]", ylabel=r"$\delta$ [rad]")
    ax.legend(fontsize=7)
    ax = axes[2]
    for j in range(mods.shape[1] if mods.size else 0):
        ax.plot(v, mods[:, j], ".-", ms=3, lw=0.8)
    ax.axhline(1.0, color="k", lw=0.5, ls="--")
    for b in doc.get("bifurcations", []):
        ax.axvline(b["mean_speed"], color="0.6", lw=0.6)
    ax.set(xlabel="<v> [m/s]", ylabel=r"$|\lambda|$", ylim=(0, 1.3))


def protocol_figure(doc, law, path, title=None):
    """Three-panel figure of one branch (one column of Fig. 11) saved to ``path``."""
    # fixed margins, not a layout engine: the labels are the same for every problem, and
    # constrained layout's extra drawing passes cost 0.1-0.2 s of every solve
    fig, axes = plt.subplots(3, 1, figsize=(4, 8))
    fig.subplots_adjust(left=0.2, right=0.96, bottom=0.06, top=0.96, hspace=0.32)
    _column(axes, doc, law, title or doc.get("problem", ""))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig11(docs, laws, titles, path):
    """The paper's Fig. 11: one column per protocol."""
    fig, axes = plt.subplots(3, len(docs), figsize=(3.2 * len(docs), 8), constrained_layout=True,
                             squeeze=False)
    for k, (doc, law, title) in enumerate(zip(docs, laws, titles)):
        _column(axes[:, k], doc, law, title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig13(doc, sim, path):
    """Upright posture (Fig. 13): delta and |lambda| vs <v>; COM moment and yaw over a stride.

    ``sim`` is a :class:`hexopt.app.simulate.SimulationResult` of one full stride at
    V_des = 0.25 m/s from the fixed point (or None).
    """
    fig, axes = plt.subplots(2, 2, figsize=(8, 6), constrained_layout=True)
    _column([None, axes[0, 0], axes[0, 1]], doc, None, "")
    if sim is not None:
        t = sim.t - sim.t[0]
        axes[1, 0].plot(t, sim.M * 1e6, "k-")
        axes[1, 0].set(xlabel="t [s]", ylabel=r"COM moment [$\mu$N m]")
        axes[1, 1].plot(t, np.degrees(sim.state[:, 2]), "k-")
        axes[1, 1].set(xlabel="t [s]", ylabel=r"yaw $\theta$ [deg]")
    fig.suptitle("upright-posture fore-aft forces (Sect. 4.1)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig12(circling_gaits, path):
    """Circling gaits (Fig. 12): COM paths over many strides and (theta, omega) drift.

    ``circling_gaits`` are ``(label, t, states)`` tuples of simulated trajectories.
    """
    fig, axes = plt.subplots(2, max(1, len(circling_gaits)), figsize=(4 * max(1, len(circling_gaits)), 7),
                             constrained_layout=True, squeeze=False)
    for k, (label, t, s) in enumerate(circling_gaits):
        axes[0, k].plot(s[:, 0], s[:, 1], lw=0.8)
        axes[0, k].set(xlabel="x [m]", ylabel="y [m]", title=label, aspect="equal")
        axes[1, k].plot(s[:, 2], s[:, 5], lw=0.5)
        axes[1, k].set(xlabel=r"$\theta$ [rad]", ylabel=r"$\omega$ [rad/s]")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig12b(doc, path):
    """Between the circling families: heading over long runs, and the force at a family end.

    ``doc`` is the ``circling_gap.json`` document of :mod:`hexopt.analysis.circling_search`.
    """
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for row in doc["speeds"]:
        theta = np.asarray(row["long_run"]["theta_rad"])
        ax1.plot(np.arange(theta.size), theta, lw=1, label=f"$V_{{des}}$={row['V_des']:.2f} m/s")
    ax1.set(xlabel="stride", ylabel=r"heading $\theta$ at left touchdown [rad]",
            title="straight gait kicked by +%.2f rad/s" % doc["speeds"][0]["long_run"]["kick_rad_s"]
            if doc["speeds"] else "")
    ax1.legend(fontsize=8)
    for end in doc["family_ends"]:
        if end.get("n_family", 0) == 0 or end["amplitude_step"] < 0:
            continue  # the mirror image has the same force, on the other tripod
        f = end["force"]
        ax2.plot(f["t_over_half"], 1e3 * np.asarray(f["force_N"]),
                 label=f"end of family from {end['pitchfork_V_des']:.3f} m/s "
                       f"($V_{{des}}$={end['last_V_des']:.4f}), leg {f['leg']}")
    ax2.axvline(1.0, color="k", lw=0.8, ls=":")
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set(xlabel=r"time in stance / ($\pi/\Omega$)", ylabel="axial force of the lifting leg [mN]",
            title="the liftoff force grazes zero at the kink")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
