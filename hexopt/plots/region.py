"""Fig. 14: the stability region in the (V_des, f) plane with the protocols' frequency laws.

Data in, figure out: the functions take :class:`~hexopt.paper.region.RegionResult` objects
or their ``to_dict()`` records (as stored in ``region.json``).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from hexopt.model.laws import PROTOCOL_FREQUENCY  # noqa: E402

#: Marker of a boundary point by the kind of eigenvalue crossing.
CROSSING_MARK = {"real +1": "o", "real -1": "s", "complex pair": "^", "jump": "x"}
#: Line style of a boundary by touchdown law (Fig. 14: solid nominal, dash-dotted Appendix).
LAW_STYLE = {"nominal": dict(color="k", ls="-"), "appendix": dict(color="tab:blue", ls="-."),
             "outward": dict(color="tab:green", ls=":")}
PROTOCOL_STYLE = {1: dict(color="tab:red", ls="--", label="protocol I (10 Hz)"),
                  2: dict(color="tab:orange", ls=":", label="protocol II (line)"),
                  3: dict(color="tab:red", ls="-", label="protocols III, IV")}


def _doc(region):
    return region.to_dict() if hasattr(region, "to_dict") else region


def rho_field(doc, f_fine):
    """Spectral radius on a fine frequency grid per column, shape (len(f_fine), n_V).

    Each column interpolates its grid values together with its located boundary points
    (rho = 1 there), so the level-1 contour passes through the located boundary, not the
    grid's linear guess.  Grid points without a gait are left out (held constant beyond
    the first and last gaits); :func:`plot_region` marks them separately.  A column
    without any gait is NaN.
    """
    out = np.full((len(f_fine), len(doc["columns"])), np.nan)
    for j, col in enumerate(doc["columns"]):
        if col.get("status") != "ok":
            continue
        pts = [(p["f_hz"], p["spectral_radius"]) for p in col["points"] if p["success"]]
        pts += [(b["f_hz"], 1.0) for b in col["boundary"] if b["status"] == "ok"]
        if not pts:
            continue
        f, r = np.array(sorted(pts)).T
        out[:, j] = np.interp(f_fine, f, r)
    return out


#: Bifurcation curves where they are not the stability boundary (crossing not dominant).
INSIDE_STYLE = dict(lw=0.7, ls=(0, (3, 2)))


def boundary_runs(curve: dict) -> list[tuple[bool, np.ndarray, np.ndarray]]:
    """A continued curve split into runs of ``on_boundary``: (on, V_des, f_hz) each.

    Neighbouring runs share their end point, so the drawn line is unbroken.
    """
    V, f, on = (np.asarray(curve[k]) for k in ("V_des", "f_hz", "on_boundary"))
    runs, start = [], 0
    for i in range(1, len(on) + 1):
        if i == len(on) or on[i] != on[start]:
            stop = min(i + 1, len(on))
            runs.append((bool(on[start]), V[start:stop], f[start:stop]))
            start = i
    return runs


def _draw_continued(ax, curve, style) -> bool:
    """Draw one continued curve: solid on the stability boundary, thin dashed inside the
    unstable region; returns whether any part is inside."""
    inside = False
    for on, V, f in boundary_runs(curve):
        if on:
            ax.plot(V, f, lw=1.6, zorder=2.5, **style)
        else:
            ax.plot(V, f, color=style["color"], zorder=2.5, **INSIDE_STYLE)
            inside = True
    return inside


def _no_gait_cells(ax, doc):
    """Hatched cells (one grid step wide) around grid points where no gait was found."""
    speeds, freqs = np.asarray(doc["speeds"], float), np.asarray(doc["freqs"], float)
    dv = float(np.min(np.diff(speeds))) if speeds.size > 1 else 0.01
    df = float(np.min(np.diff(freqs))) if freqs.size > 1 else 0.5
    n = 0
    for col in doc["columns"]:
        pts = col.get("points") or [{"f_hz": f, "success": False} for f in freqs]
        for p in pts:
            if not p["success"]:
                ax.add_patch(Rectangle((col["V_des"] - dv / 2, p["f_hz"] - df / 2), dv, df,
                                       facecolor="white", edgecolor="0.45", hatch="////",
                                       lw=0.0, zorder=1.5))
                n += 1
    return n


def plot_region(regions, ax=None, protocols=True, shade="nominal"):
    """Draw the regions' boundaries, the shaded unstable set of ``shade`` and the protocols.

    Parameters
    ----------
    regions : list of RegionResult or dict
    ax : matplotlib Axes, optional
    protocols : bool
        Draw the frequency laws of protocols I-IV.
    shade : str
        Touchdown law whose unstable region is shaded.

    Returns
    -------
    matplotlib Axes
    """
    docs = [_doc(r) for r in regions]
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.8), constrained_layout=True)
    handles = []
    vmin = min(min(d["speeds"]) for d in docs)
    vmax = max(max(d["speeds"]) for d in docs)
    fmin = min(min(d["freqs"]) for d in docs)
    fmax = max(max(d["freqs"]) for d in docs)
    for d in docs:
        if d["touchdown"] != shade:
            continue
        f_fine = np.linspace(fmin, fmax, 1501)
        z = np.ma.masked_invalid(rho_field(d, f_fine))
        if len(d["speeds"]) > 1:
            ax.contourf(d["speeds"], f_fine, z, levels=[1.0, np.inf], colors=["0.8"])
        handles.append(Patch(color="0.8", label=f"unstable ({shade} touchdown)"))
        if _no_gait_cells(ax, d):
            handles.append(Patch(facecolor="white", edgecolor="0.45", hatch="////",
                                 label="no gait found (grid cell)"))
    kinds, inside = set(), False
    for d in docs:
        style = LAW_STYLE.get(d["touchdown"], dict(color="tab:purple", ls="--"))
        continued = [c for c in d.get("continued_curves", []) if c.get("status") == "ok"]
        if continued:
            for c in continued:
                inside |= _draw_continued(ax, c, style)
        else:  # no continuation: chain the located points column to column
            for c in d["curves"]:
                ax.plot(c["V_des"], c["f_hz"], lw=1.6, **style)
        handles.append(Line2D([], [], lw=1.6, label=f"rho = 1, {d['touchdown']} touchdown", **style))
        for b in d["boundary"]:
            if b["status"] == "ok":
                kinds.add(b["crossing"])
                ax.plot(b["V_des"], b["f_hz"], CROSSING_MARK.get(b["crossing"], "x"),
                        color=style["color"], mfc="none", ms=3, mew=0.6, zorder=3)
    if inside:
        handles.append(Line2D([], [], color="0.3", **INSIDE_STYLE,
                              label="bifurcation inside the unstable region"))
    for k in sorted(kinds):
        handles.append(Line2D([], [], marker=CROSSING_MARK.get(k, "x"), color="k", mfc="none",
                              ls="", ms=3, label=f"column root (Brent): {k}"))
    if protocols:
        v = np.linspace(vmin, vmax, 200)
        for n, style in PROTOCOL_STYLE.items():
            ax.plot(v, PROTOCOL_FREQUENCY[n](v), lw=1.2, **style)
            handles.append(Line2D([], [], lw=1.2, **style))
    ax.set(xlim=(vmin, vmax), ylim=(fmin, fmax), xlabel=r"$V_{des}$ [m/s]",
           ylabel="leg cycle frequency f [Hz]")
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              borderaxespad=0.0)
    return ax


def region_figure(regions, path, title="Stability region of straight gaits (cf. Fig. 14)"):
    """Save the Fig. 14 plot of ``regions`` to ``path``."""
    fig, ax = plt.subplots(figsize=(9, 5.2), constrained_layout=True)
    plot_region(regions, ax=ax)
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
