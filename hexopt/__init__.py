"""hexopt: periodic gaits, stability and optimal designs of the hexapedal lateral-leg-spring
insect model of Seipel, Holmes & Full (2004, Biol. Cybern. 91:76-90).

Start from a problem file (``hexopt validate problems/preferred.yaml``) or from Python with
:func:`hexopt.app.problem.load_problem`.  This module imports nothing heavy, so the command line
stays fast.
"""

__version__ = "0.1.0"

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
