"""hexopt: periodic gaits, stability and optimal designs of the hexapedal lateral-leg-spring
insect model of Seipel, Holmes & Full (2004, Biol. Cybern. 91:76-90).

Start from a problem file (``hexopt validate problems/preferred.yaml``) or from Python with
:func:`hexopt.problem.load_problem`.  This module imports nothing heavy, so the command line
stays fast.
"""

__version__ = "0.1.0"
