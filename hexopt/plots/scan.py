"""Figures of a parameter scan: the margin's distribution, a 2-parameter margin map (like
Fig. 14, over any pair of varied parameters) and the Sobol' indices.

Data in, figure out: the functions read the scan's Parquet file (a few columns) or the
``indices`` of its summary.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["scan_figures", "margin_histogram", "margin_map", "indices_figure"]

LABELS = {"margin": "margin 1 - rho [-]", "mean_speed": "<v> [m/s]",
          "spectral_radius": "rho [-]", "stride_period": "stride period [s]",
          "stable": "stable (0/1)"}


def _columns(path, names):
    import pyarrow.parquet as pq
    t = pq.read_table(path, columns=list(names))
    return {n: np.asarray(t.column(n).to_numpy(zero_copy_only=False)) for n in names}


def margin_histogram(cols, path, title):
    """Histogram of the margin of the samples with a gait; the title gives the stable
    fraction of all samples."""
    ok = cols["success"].astype(bool)
    m = cols["margin"][ok].astype(float)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.hist(m, bins=min(60, max(10, int(np.sqrt(m.size)))), color="tab:blue", alpha=0.8)
    ax.axvline(0.0, color="k", lw=1)
    n = ok.size
    stable = int(cols["stable"].astype(bool).sum())
    ax.set_xlabel(LABELS["margin"])
    ax.set_ylabel("samples")
    ax.set_title(f"{title}: {stable}/{n} stable ({stable / max(n, 1):.1%}), "
                 f"{n - ok.sum()} without a gait", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def margin_map(cols, x, y, units, path, grid_shape=None, title=""):
    """Margin over the varied parameters ``x`` and ``y``.

    On a 2-parameter grid (``grid_shape``, row major with ``y`` fastest when ``x`` comes
    first) a filled map with the stability boundary rho = 1 (margin 0) drawn as a contour;
    otherwise a scatter coloured by margin.  Samples without a gait are crosses.
    """
    ok = cols["success"].astype(bool)
    X, Y, M = (cols[x].astype(float), cols[y].astype(float), cols["margin"].astype(float))
    fig, ax = plt.subplots(figsize=(5.5, 4.4))
    lim = np.nanmax(np.abs(M[ok])) if ok.any() else 1.0
    if grid_shape is not None:
        Xg, Yg, Mg = (a.reshape(grid_shape) for a in (X, Y, np.where(ok, M, np.nan)))
        pc = ax.pcolormesh(Xg, Yg, Mg, cmap="RdBu", vmin=-lim, vmax=lim, shading="nearest")
        if np.nanmin(Mg) < 0 < np.nanmax(Mg) and min(grid_shape) > 1:
            ax.contour(Xg, Yg, Mg, levels=[0.0], colors="k", linewidths=1.5)
    else:
        pc = ax.scatter(X[ok], Y[ok], c=M[ok], cmap="RdBu", vmin=-lim, vmax=lim, s=8)
    if (~ok).any():
        ax.plot(X[~ok], Y[~ok], "kx", ms=4, label="no gait")
        ax.legend(loc="best", fontsize=8)
    fig.colorbar(pc, ax=ax, label=LABELS["margin"] + (" (black line: rho = 1)"
                                                      if grid_shape is not None else ""))
    ax.set_xlabel(f"{x} [{units.get(x, '')}]")
    ax.set_ylabel(f"{y} [{units.get(y, '')}]")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def indices_figure(indices: dict, out_dir) -> str:
    """Bars of the first-order (S1) and total (ST) Sobol' indices with their confidence
    intervals, one panel per output; written to ``out_dir/sobol_indices.png``."""
    from pathlib import Path
    outputs = list(indices)
    fig, axes = plt.subplots(1, len(outputs), figsize=(4.2 * len(outputs), 3.8), squeeze=False)
    for ax, name in zip(axes[0], outputs):
        table = indices[name]["indices"]
        params = list(table)
        k = np.arange(len(params))
        for off, key, color in ((-0.2, "S1", "tab:blue"), (0.2, "ST", "tab:orange")):
            vals = [table[p][key] for p in params]
            errs = [table[p][key + "_conf"] for p in params]
            ax.bar(k + off, vals, 0.4, yerr=errs, color=color, label=key, capsize=2)
        ax.set_xticks(k, params, rotation=60, fontsize=8)
        ax.set_title(f"{LABELS.get(name, name)} ({indices[name]['blocks_used']} blocks, "
                     f"{indices[name]['blocks_dropped']} dropped)", fontsize=8)
        ax.axhline(0, color="k", lw=0.6)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(out_dir) / "sobol_indices.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path.name


def scan_figures(path, out_dir, *, names, units, map_axes=None, grid_shape=None,
                 title="scan") -> dict:
    """Write the histogram and, with ``map_axes``, the margin map; returns role -> file."""
    from pathlib import Path
    out_dir = Path(out_dir)
    wanted = set(names) | {"success", "margin", "stable"}
    cols = _columns(path, sorted(wanted))
    files = {"histogram": margin_histogram(cols, out_dir / "margin_histogram.png", title).name}
    if map_axes is not None:
        x, y = map_axes
        # a full 2-parameter grid reshapes into a map (pcolormesh takes 2-D X and Y as
        # they are, whichever parameter varies fastest); anything else is a scatter
        shape = tuple(grid_shape) if grid_shape is not None and set(names) == {x, y} \
            and len(names) == 2 else None
        files["map"] = margin_map(cols, x, y, units, out_dir / f"map_{map_axes[0]}_{map_axes[1]}.png",
                                  shape, title).name
    return files
