"""Figures of gait sensitivities and basins of attraction.  Data in, matplotlib Figure out."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def ranked_bars(rows, result="margin", title=None, top=12):
    """Horizontal bars of the elasticities d ln y / d ln p, largest |elasticity| on top.

    Parameters
    ----------
    rows : sequence of (parameter, derivative, elasticity)
        As :meth:`hexopt.analysis.sensitivity.Sensitivity.ranked` gives them (NaN
        elasticities are left out).
    result : str
        Name of y, for the axis label.
    """
    rows = [r for r in rows if np.isfinite(r[2])][:top]
    fig, ax = plt.subplots(figsize=(6.0, 0.32 * len(rows) + 1.4))
    names = [r[0] for r in rows][::-1]
    el = np.array([r[2] for r in rows][::-1])
    ax.barh(names, el, color=np.where(el > 0, "tab:blue", "tab:red"))
    for k, (_, d, e) in enumerate(rows[::-1]):
        ax.annotate(f"{d:+.3g}", (e, k), xytext=(3 if e >= 0 else -3, 0),
                    textcoords="offset points", ha="left" if e >= 0 else "right",
                    va="center", fontsize=7)
    ax.axvline(0.0, color="k", lw=0.6)
    ax.set(xlabel=f"elasticity d ln {result} / d ln p  (labels: d {result} / d p, SI)")
    lo, hi = min(el.min(initial=0), 0), max(el.max(initial=0), 0)
    pad = 0.25 * (hi - lo or 1.0)
    ax.set_xlim(lo - pad, hi + pad)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def basin_slice(sl, marks=(), title=None, units=None):
    """One 2-D basin slice: where the kicked gait returns, with marked kicks.

    Parameters
    ----------
    sl : dict
        A slice of :class:`~hexopt.results.records.BasinRecord` (``x``, ``y``, ``x_values``,
        ``y_values``, ``returns``, ``strides_to_return``).
    marks : sequence of (label, dx, dy)
        Kicks to mark (e.g. the perturbations of Figs. 9-10, projected on the slice).
    units : dict, optional
        Coordinate -> unit for the axis labels.
    """
    units = units or {"v": "m/s", "delta": "rad", "omega": "rad/s"}
    x, y = np.asarray(sl["x_values"], float), np.asarray(sl["y_values"], float)
    ret = np.asarray(sl["returns"], bool)
    n = np.asarray([[np.nan if s is None else s for s in row] for row in sl["strides_to_return"]],
                   float)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    shown = np.where(ret, n, np.nan)
    mesh = ax.pcolormesh(x, y, shown, shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="strides to return (white: does not return)")
    ax.plot(0, 0, "w+", ms=8)
    for k, (label, dx, dy) in enumerate(marks):
        ax.plot(dx, dy, "*^sD"[k % 4], color="r", ms=8, mfc="none" if k % 2 else "r",
                label=f"{label}: ({dx:+.3g}, {dy:+.3g})")
    if marks:
        ax.legend(fontsize=6, loc="lower left", framealpha=0.9)
    ax.set(xlabel=f"kick of {sl['x']} [{units[sl['x']]}]",
           ylabel=f"kick of {sl['y']} [{units[sl['y']]}]")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def basin_extents(rows, title=None):
    """Basin extents along a speed range.

    Parameters
    ----------
    rows : sequence of (V_des, extents, spectral radius, max_kick)
        ``extents``: coordinate -> {"minus", "plus"} (None: every kick up to
        ``max_kick[coordinate]`` returned, drawn there as an open triangle, a lower bound).
    """
    coords = ("v", "delta", "omega")
    units = {"v": "m/s", "delta": "rad", "omega": "rad/s"}
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    V = np.array([r[0] for r in rows])
    for ax, c in zip(axes, coords):
        for sign, style, color in (("plus", "o-", "tab:blue"), ("minus", "s--", "tab:orange")):
            vals = np.array([np.nan if r[1][c][sign] is None else abs(r[1][c][sign]) for r in rows])
            ax.plot(V, vals, style, color=color, label=f"{sign} kick")
            top = np.array([r[3][c] if r[1][c][sign] is None else np.nan for r in rows])
            ax.plot(V, top, "^", mfc="none", color=color)
        ax.set(xlabel="V_des [m/s]", ylabel=f"largest |kick| of {c} [{units[c]}]", yscale="log")
        tw = ax.twinx()
        tw.plot(V, [r[2] for r in rows], "k:", lw=0.8, marker=".")
        tw.set_ylabel("spectral radius (dotted)", fontsize=8)
        ax.legend(fontsize=7, title="open triangle: >= largest searched", title_fontsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
