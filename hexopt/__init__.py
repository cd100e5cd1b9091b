"""hexopt: periodic gaits, stability and optimal designs of the hexapedal lateral-leg-spring
insect model of Seipel, Holmes & Full (2004, Biol. Cybern. 91:76-90).

Start from a problem file (``hexopt validate problems/preferred.yaml``) or from Python with
:func:`hexopt.app.problem.load_problem`.  This module imports nothing heavy, so the command line
stays fast.
"""

import os as _os

__version__ = "0.1.0"

#: One BLAS thread per process, unless the user chose otherwise.  OpenBLAS (CasADi's, under
#: Ipopt's MUMPS, and numpy's) starts a thread per core, and its idle threads spin: beside
#: hexopt's worker processes they took cores from the other workers (Fig. 14 on 2 cores:
#: 41.6 s with 9.4 s of system time, 33.4 s and 1.2 s with one thread).  The thread count
#: also decided MUMPS's last bits, so results depended on the machine's core count.  Set
#: before anything loads a BLAS library; child processes inherit it.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"
_os.environ.setdefault(BLAS_THREADS_ENV, "1")

# The main entry points, imported on first use so ``import hexopt`` stays light.
_LAZY = {
    "Params": "hexopt.params", "Design": "hexopt.params",
    "solve_gait": "hexopt.analysis.gait", "SolverOptions": "hexopt.analysis.gait",
    "Gait": "hexopt.analysis.gait", "continue_branch": "hexopt.analysis.continuation",
    "locate_crossings": "hexopt.analysis.bifurcation", "load_problem": "hexopt.app.problem",
    "Simulator": "hexopt.sim.simulator", "GaitRecord": "hexopt.results.records",
    "Solution": "hexopt.results.schema", "animate": "hexopt.app.animate",
}
__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hexopt' has no attribute {name!r}")
