"""Sobol' first-order and total indices (SALib) of scan outputs on Saltelli's design.

The outputs come in the row layout of :func:`hexopt.analysis.sampling.saltelli` (blocks of
``d + 2`` rows: ``A_j``, ``AB_j^(1..d)``, ``B_j``), which is the layout
``SALib.analyze.sobol.analyze(..., calc_second_order=False)`` reads: its estimators are
Saltelli et al. (2010) for S1 and Jansen's for ST, with bootstrap confidence intervals.

Failed samples (no gait, so no margin or <v>) cannot be given a value without inventing
one.  A block with any failed row is therefore left out whole, for every output, and the
indices are those of the output *on the region of parameter space where the gait exists*
(conditioned on success), estimated from the complete blocks; :class:`IndexTable` says how
many blocks were used and how many dropped.  When many blocks are dropped, the indices of
the success indicator itself (``stable``, a 0/1 output that every row has) are the ones
that describe where gaits fail.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["IndexTable", "sobol_indices", "complete_blocks"]


@dataclass(frozen=True)
class IndexTable:
    """Sobol' indices of one output.

    Attributes
    ----------
    output : str
        Name of the output (``margin``, ``mean_speed``, ...).
    names : tuple of str
        Parameters, in column order.
    S1, S1_conf, ST, ST_conf : tuple of float
        First-order and total indices [-] and the half-widths of their ``conf_level``
        bootstrap confidence intervals, one per parameter.
    blocks_used, blocks_dropped : int
        Saltelli blocks with every row solved (used) and with a failed row (left out).
    conf_level : float
    """

    output: str
    names: tuple
    S1: tuple
    S1_conf: tuple
    ST: tuple
    ST_conf: tuple
    blocks_used: int
    blocks_dropped: int
    conf_level: float = 0.95

    def to_dict(self) -> dict:
        return {"output": self.output, "blocks_used": self.blocks_used,
                "blocks_dropped": self.blocks_dropped, "conf_level": self.conf_level,
                "indices": {n: {"S1": s1, "S1_conf": c1, "ST": st, "ST_conf": ct}
                            for n, s1, c1, st, ct in zip(self.names, self.S1, self.S1_conf,
                                                         self.ST, self.ST_conf)}}


def complete_blocks(y: np.ndarray, d: int) -> np.ndarray:
    """Mask (n_blocks,) of the Saltelli blocks of ``y`` (n_blocks (d + 2),) without NaN."""
    y = np.asarray(y, float)
    if y.size % (d + 2):
        raise ValueError(f"{y.size} outputs are not whole Saltelli blocks of {d + 2} rows")
    return np.all(np.isfinite(y.reshape(-1, d + 2)), axis=1)


def sobol_indices(y, names, output: str = "y", *, keep=None, num_resamples: int = 200,
                  conf_level: float = 0.95, seed: int = 0) -> IndexTable:
    """First-order and total Sobol' indices of ``y`` on Saltelli's design (SALib).

    Parameters
    ----------
    y : array_like, shape (n_blocks (d + 2),)
        Output of every row (NaN for a failed sample).
    names : sequence of str
        The d parameters.
    output : str
        Name of the output, for the table.
    keep : ndarray of bool, shape (n_blocks,), optional
        Blocks to use (default: those of ``y`` without NaN, :func:`complete_blocks`).  Pass
        one mask for several outputs so that they are estimated on the same blocks.
    num_resamples : int
        Bootstrap resamples of the confidence intervals.
    conf_level : float
    seed : int
        Seed of the bootstrap.
    """
    from SALib.analyze import sobol as salib_sobol

    names = tuple(names)
    d = len(names)
    y = np.asarray(y, float)
    keep = complete_blocks(y, d) if keep is None else np.asarray(keep, bool)
    blocks = y.reshape(-1, d + 2)
    used = blocks[keep]
    if used.shape[0] < 2:
        nan = (float("nan"),) * d
        return IndexTable(output, names, nan, nan, nan, nan, int(keep.sum()),
                          int((~keep).sum()), conf_level)
    problem = {"num_vars": d, "names": list(names), "bounds": [[0.0, 1.0]] * d}
    res = salib_sobol.analyze(problem, used.ravel(), calc_second_order=False,
                              num_resamples=num_resamples, conf_level=conf_level, seed=seed)
    as_tuple = lambda key: tuple(float(v) for v in np.asarray(res[key], float))  # noqa: E731
    return IndexTable(output, names, as_tuple("S1"), as_tuple("S1_conf"), as_tuple("ST"),
                      as_tuple("ST_conf"), int(keep.sum()), int((~keep).sum()), conf_level)
