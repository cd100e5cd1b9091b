"""Figures of Sect. 4.3: leg moments (Fig. 15), the moment-margin Pareto front, the hip-shift
experiment and touchdown-law margins.  Data in, matplotlib Figure out."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

LEG_STYLE = ("-", "--", "-.")
LEG_NAME = ("front (1)", "middle (2)", "hind (3)")


def fig15_moments(series, title=None):
    """Fig. 15: (a) COM moments of legs 1-3 over the left stance, (b) coxa-femur moments,
    (c) the tripod totals about the COM (solid) and the joints (dashed).

    Parameters
    ----------
    series : MomentSeries
        The left stance (``hexopt.design.moments.stance_moments(gait)[0]``).
    """
    fig, axes = plt.subplots(3, 1, figsize=(5.5, 7.5), sharex=True)
    t = 1e3 * series.tau
    scale = 1e6  # N m -> uN m
    for i in range(3):
        axes[0].plot(t, scale * series.M_com[:, i], "k" + LEG_STYLE[i], label=LEG_NAME[i])
        axes[1].plot(t, scale * series.M_joint[:, i], "k" + LEG_STYLE[i], label=LEG_NAME[i])
    axes[2].plot(t, scale * series.total_com, "k-", label="about the COM")
    axes[2].plot(t, scale * series.total_joint, "k--", label="about the coxa-femur joints")
    for ax, lab in zip(axes, ("a  COM moments", "b  coxa-femur moments", "c  totals")):
        ax.axhline(0.0, color="0.7", lw=0.5)
        ax.set_ylabel("moment [uN m]")
        ax.set_title(lab, loc="left", fontsize=10)
        ax.legend(fontsize=7, loc="best")
    axes[2].set_xlabel("time since left touchdown [ms]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def pareto(front, marks):
    """Moment cost against stability margin.

    Parameters
    ----------
    front : list of dict
        Points with ``margin`` and ``moment_cost_N2m2s`` (re-checked values).
    marks : dict
        ``label -> (margin, cost)`` of designs to mark (the paper's, the optima).
    """
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pts = sorted((p["margin"], p["moment_cost_N2m2s"]) for p in front)
    if pts:
        m, c = np.array(pts).T
        ax.plot(m, 1e11 * c, "k.-", label="epsilon-constraint front (re-checked)")
    symbols = iter(("r*", "bs", "g^", "mD", "co"))
    for label, (m, c) in marks.items():
        ax.plot([m], [1e11 * c], next(symbols), ms=9, label=label)
    ax.axvline(0.0, color="0.6", lw=0.6, ls=":")
    ax.set(xlabel="stability margin 1 - max|lambda|",
           ylabel="moment cost  int sum M_cf^2 dt  [1e-11 N^2 m^2 s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def dshift(rows, speeds):
    """Spectral radius and front/hind peak joint moments against the hip shift s.

    ``rows``: dicts with ``V_des``, ``shift_m``, ``l_follows_shift``, ``spectral_radius``,
    ``peak_joint_per_leg_N_m``.
    """
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(speeds)))
    for V, col in zip(speeds, colors):
        for follows, ls in ((False, "--"), (True, "-")):
            sel = sorted((r for r in rows if r["V_des"] == V and r["l_follows_shift"] == follows
                          and r.get("success")), key=lambda r: r["shift_m"])
            if not sel:
                continue
            s = 1e3 * np.array([r["shift_m"] for r in sel])
            axes[0].plot(s, [r["spectral_radius"] for r in sel], ls, color=col,
                         label=f"{V:g} m/s, l {'recomputed' if follows else 'kept'}")
            pk = 1e6 * np.array([r["peak_joint_per_leg_N_m"] for r in sel])
            axes[1].plot(s, pk[:, 0], ls, color=col)
            axes[2].plot(s, pk[:, 2], ls, color=col)
    axes[0].axhline(1.0, color="r", lw=0.6)
    axes[0].set(xlabel="hip shift s [mm]", ylabel="max |lambda| (nontrivial)")
    axes[1].set(xlabel="hip shift s [mm]", ylabel="front leg peak |M_cf| [uN m]")
    axes[2].set(xlabel="hip shift s [mm]", ylabel="hind leg peak |M_cf| [uN m]")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    return fig


def margins_by_speed(curves):
    """Stability margin against V_des, one line per protocol: ``label -> (speeds, margins)``."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, (v, m) in curves.items():
        ax.plot(v, m, "o-", label=label)
    ax.axhline(0.0, color="r", lw=0.6)
    ax.set(xlabel="V_des [m/s]", ylabel="stability margin 1 - max|lambda|")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def save(fig, path):
    """Write ``fig`` to ``path`` (PNG, 150 dpi) and close it."""
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path
