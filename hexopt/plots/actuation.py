"""Figures of the optimal-control study (``results/optimal_control.md``): data in, figure out."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def fronts(series: dict, paper: dict, key: str, ylabel: str, title: str):
    """``series``: label -> list of {margin, <key>, success} rows; ``paper``: the paper's gait."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, rows in series.items():
        ok = [r for r in rows if r.get("success")]
        if ok:
            ax.plot([r["margin"] for r in ok], [r[key] for r in ok], "o-", label=label)
    ax.plot([paper["margin"]], [paper[key]], "k*", ms=12, label="paper's inputs and feet")
    ax.set_xlabel("stability margin 1 - spectral radius [-]")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def schedules(paper: dict, optimum: dict, label: str):
    """l_i, d_i and axial forces of legs 1-3 over the left stance: paper's against an optimum.

    Each argument: {tau_s (n,), l (3, n), d (3, n), F (3, n)} in s, m, m, N.
    """
    fig, axes = plt.subplots(3, 1, figsize=(6, 8), sharex=True)
    for key, ax, unit in zip(("l", "d", "F"), axes, ("m", "m", "N")):
        for i in range(3):
            c = f"C{i}"
            ax.plot(paper["tau_s"], np.asarray(paper[key])[i], "--", color=c,
                    label=f"leg {i + 1}, paper" if key == "l" else None)
            ax.plot(optimum["tau_s"], np.asarray(optimum[key])[i], "-", color=c,
                    label=f"leg {i + 1}, {label}" if key == "l" else None)
        ax.set_ylabel(f"{key} [{unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("stance time tau [s]")
    fig.tight_layout()
    return fig


def save(fig, path):
    fig.savefig(path, dpi=110)
    plt.close(fig)
